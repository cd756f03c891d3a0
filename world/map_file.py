"""The project's metric map file (``"format": "swarm-map"``, versions 1 and 2) and `load_map` /
`save_map`.

A map file is UTF-8 JSON::

    {
      "format": "swarm-map",            # required, exactly this
      "version": 2,                     # required; this reader knows versions 1 and 2
      "name": "default_city",
      "frame": "ENU",                   # x east, y north (REP-103); only "ENU"
      "units": "m",                     # only "m"
      "description": "...",             # optional, ignored
      "bounds": [xmin, ymin, xmax, ymax],
      "buildings": [                    # every building; id == index
        {"id": 0, "name": "red_office", "height_m": 16.0,
         "footprint": [[x, y], ...],    # >= 3 vertices, simple polygon, not closed
         "appearance": {"base_rgb": [r, g, b], "window_rgb": [...], "door_rgb": [...],
                        "window_spacing_m": 3.0, "floor_height_m": 3.0,
                        "window_width_frac": 0.5, "window_height_frac": 0.5,
                        "pattern": "grid|bands|plain|columns", "band_rgb": [...]}},
        ...],
      "clutter": [                      # optional; seen by the camera, unknown to robots
        {"kind": "tree|car", "center": [x, y], "radius_m": 1.2, "height_m": 5.0,
         "yaw_rad": 0.0, "rgb": [r, g, b]}, ...],
      "route": [[x, y], ...],           # closed loop: the last waypoint connects to the first
      "landmarks": [12, 3, ...],        # version 2, optional: building ids of the classifier's
                                        # classes in class order; absent = every building (id order)
      "metadata": {...}                 # version 2, optional: free JSON object (import summary)
    }

Version 1 is version 2 without "landmarks" and "metadata" (every building is a landmark);
`save_map` writes version 1 when a map uses neither, so version-1 readers still read it.

Rules: ids are 0..m-1 in order; names are unique; footprints may be clockwise (they are
reversed to counter-clockwise on load) and may repeat the first vertex at the end (dropped);
`appearance` keys other than the three colours are optional (defaults of `Appearance`); clutter
`yaw_rad` and `rgb` are optional. Unknown keys are errors (they are usually typos). Every
problem raises one `MapError` "<file>: <problem>".

`load_map` also reads GeoJSON (``.geojson``, or ``.json`` holding a ``FeatureCollection``)
through `world.geojson_import`.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from world.city_map import Appearance, Building, CityMap, Clutter
from world.map_validation import clean_footprint, fail, read_json, validate_city

FORMAT = "swarm-map"
VERSION = 2
VERSIONS = (1, 2)
_TOP_KEYS_V1 = {
    "format",
    "version",
    "name",
    "frame",
    "units",
    "description",
    "bounds",
    "buildings",
    "clutter",
    "route",
}
_TOP_KEYS = {1: _TOP_KEYS_V1, 2: _TOP_KEYS_V1 | {"landmarks", "metadata"}}
_BUILDING_KEYS = {"id", "name", "footprint", "height_m", "appearance"}
_APPEARANCE_KEYS = {
    "base_rgb",
    "window_rgb",
    "door_rgb",
    "window_spacing_m",
    "floor_height_m",
    "window_width_frac",
    "window_height_frac",
    "pattern",
    "band_rgb",
}
_CLUTTER_KEYS = {"kind", "center", "radius_m", "height_m", "yaw_rad", "rgb"}


# ---- loading ---------------------------------------------------------------------------------
def load_map(path: str | os.PathLike) -> CityMap:
    """Read a swarm-map JSON file or a GeoJSON FeatureCollection; MapError on any problem."""
    path = Path(path)
    source = str(path)
    suffix = path.suffix.lower()
    if suffix not in (".json", ".geojson"):
        raise fail(
            source, f"unknown map file extension {path.suffix!r} (expected .json or .geojson)"
        )
    data = read_json(path)
    if isinstance(data, dict) and data.get("type") == "FeatureCollection":
        # here, not at module level: the GeoJSON importer pulls in shapely and pymap3d, which a
        # process loading a swarm-map file (every agent) never needs
        from world.geojson_import import city_from_geojson

        return city_from_geojson(data, source)
    if suffix == ".geojson":
        raise fail(source, "GeoJSON file must be a FeatureCollection")
    return city_from_document(data, source)


def city_from_document(data: object, source: str) -> CityMap:
    """Build and validate a CityMap from a parsed swarm-map document."""
    if not isinstance(data, dict):
        raise fail(source, "top level must be a JSON object")
    if data.get("format") != FORMAT:
        raise fail(
            source,
            f"unknown map format {data.get('format')!r} (expected {FORMAT!r} or a "
            "GeoJSON FeatureCollection)",
        )
    version = data.get("version")
    if isinstance(version, bool) or version not in VERSIONS:
        raise fail(
            source, f"unsupported {FORMAT} version {version!r} (this reader knows {list(VERSIONS)})"
        )
    _check_keys(
        data,
        _TOP_KEYS[version],
        {"format", "version", "name", "bounds", "buildings", "route"},
        source,
        "map",
    )
    if data.get("frame", "ENU") != "ENU":
        raise fail(source, f"frame {data.get('frame')!r} is not supported (only 'ENU')")
    if data.get("units", "m") != "m":
        raise fail(source, f"units {data.get('units')!r} are not supported (only 'm')")
    name = data["name"]
    if not isinstance(name, str) or not name:
        raise fail(source, "name must be a non-empty string")
    bounds = _numbers(data["bounds"], (4,), source, "bounds")
    raw_buildings = data["buildings"]
    if not isinstance(raw_buildings, list):
        raise fail(source, "buildings must be a list")
    if not raw_buildings:
        raise fail(source, "map has no buildings (landmarks)")
    buildings = tuple(_building(raw, k, source) for k, raw in enumerate(raw_buildings))
    raw_clutter = data.get("clutter", [])
    if not isinstance(raw_clutter, list):
        raise fail(source, "clutter must be a list")
    clutter = tuple(_clutter(raw, k, source) for k, raw in enumerate(raw_clutter))
    route = _numbers(data["route"], (None, 2), source, "route")
    landmarks = data.get("landmarks")
    if landmarks is not None and not (
        isinstance(landmarks, list)
        and all(isinstance(i, int) and not isinstance(i, bool) for i in landmarks)
    ):
        raise fail(source, "landmarks must be a list of building ids (integers)")
    metadata = data.get("metadata", {})
    if not isinstance(metadata, dict):
        raise fail(source, "metadata must be a JSON object")
    city = CityMap(
        name=name,
        buildings=buildings,
        bounds=tuple(float(v) for v in bounds),
        route=route,
        clutter=clutter,
        landmark_ids=None if landmarks is None else tuple(landmarks),
        metadata=metadata,
    )
    return validate_city(city, source)


def _check_keys(obj: object, allowed: set, required: set, source: str, what: str) -> None:
    if not isinstance(obj, dict):
        raise fail(source, f"{what} must be a JSON object")
    unknown = sorted(set(obj) - allowed)
    if unknown:
        raise fail(source, f"{what}: unknown key(s) {unknown}")
    missing = sorted(required - set(obj))
    if missing:
        raise fail(source, f"{what}: missing key(s) {missing}")


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _numbers(value: object, shape: tuple, source: str, what: str) -> np.ndarray:
    """A nested JSON list of numbers as a float array of `shape` (None = any length)."""
    if len(shape) == 1:
        ok = isinstance(value, list) and all(_is_number(v) for v in value)
        ok = ok and (shape[0] is None or len(value) == shape[0])
    else:
        ok = isinstance(value, list) and all(
            isinstance(row, list) and len(row) == shape[1] and all(_is_number(v) for v in row)
            for row in value
        )
    if not ok:
        want = f"{shape[0]} numbers" if len(shape) == 1 else "a list of [x, y] number pairs"
        raise fail(source, f"{what} must be {want}")
    arr = (
        np.asarray(value, dtype=float).reshape(-1, *shape[1:])
        if value
        else np.zeros((0, *shape[1:]))
    )
    if not np.all(np.isfinite(arr)):
        raise fail(source, f"{what}: non-finite number")
    return arr


def _number(obj: dict, key: str, source: str, what: str, default: float | None = None) -> float:
    value = obj.get(key, default)
    if not _is_number(value) or not math.isfinite(value):
        raise fail(source, f"{what}: {key} must be a finite number, got {value!r}")
    return float(value)


def _rgb(value: object, source: str, what: str) -> tuple[int, int, int]:
    if not (
        isinstance(value, list)
        and len(value) == 3
        and all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255 for c in value)
    ):
        raise fail(source, f"{what}: colour must be [r, g, b] integers 0..255, got {value!r}")
    return (value[0], value[1], value[2])


def _building(raw: object, index: int, source: str) -> Building:
    what = f"building #{index}"
    _check_keys(raw, _BUILDING_KEYS, _BUILDING_KEYS, source, what)
    bid = raw["id"]
    if not isinstance(bid, int) or isinstance(bid, bool):
        raise fail(source, f"{what}: id must be an integer, got {bid!r}")
    what = f"building {bid} ({raw['name']!r})"
    if not isinstance(raw["name"], str) or not raw["name"].strip():
        raise fail(source, f"{what}: name must be a non-empty string")
    footprint = clean_footprint(
        _numbers(raw["footprint"], (None, 2), source, f"{what} footprint"), source, what
    )
    return Building(
        id=bid,
        name=raw["name"],
        footprint=footprint,
        height_m=_number(raw, "height_m", source, what),
        appearance=appearance_from_dict(raw["appearance"], source, what),
    )


def appearance_from_dict(raw: object, source: str, what: str) -> Appearance:
    what = f"{what} appearance"
    _check_keys(raw, _APPEARANCE_KEYS, {"base_rgb", "window_rgb", "door_rgb"}, source, what)
    defaults = Appearance((0, 0, 0), (0, 0, 0), (0, 0, 0))
    pattern = raw.get("pattern", defaults.pattern)
    if pattern not in Appearance.PATTERNS:
        raise fail(
            source,
            f"{what}: unknown appearance pattern {pattern!r} "
            f"(known: {', '.join(Appearance.PATTERNS)})",
        )
    return Appearance(
        base_rgb=_rgb(raw["base_rgb"], source, f"{what} base_rgb"),
        window_rgb=_rgb(raw["window_rgb"], source, f"{what} window_rgb"),
        door_rgb=_rgb(raw["door_rgb"], source, f"{what} door_rgb"),
        window_spacing_m=_number(raw, "window_spacing_m", source, what, defaults.window_spacing_m),
        floor_height_m=_number(raw, "floor_height_m", source, what, defaults.floor_height_m),
        window_width_frac=_number(
            raw, "window_width_frac", source, what, defaults.window_width_frac
        ),
        window_height_frac=_number(
            raw, "window_height_frac", source, what, defaults.window_height_frac
        ),
        pattern=pattern,
        band_rgb=_rgb(raw.get("band_rgb", list(defaults.band_rgb)), source, f"{what} band_rgb"),
    )


def _clutter(raw: object, index: int, source: str) -> Clutter:
    what = f"clutter {index}"
    _check_keys(raw, _CLUTTER_KEYS, {"kind", "center", "radius_m", "height_m"}, source, what)
    center = _numbers(raw["center"], (2,), source, f"{what} center")
    defaults = Clutter("tree", (0.0, 0.0), 1.0, 1.0)
    return Clutter(
        kind=raw["kind"] if isinstance(raw["kind"], str) else repr(raw["kind"]),
        center=(float(center[0]), float(center[1])),
        radius_m=_number(raw, "radius_m", source, what),
        height_m=_number(raw, "height_m", source, what),
        yaw_rad=_number(raw, "yaw_rad", source, what, defaults.yaw_rad),
        rgb=_rgb(raw.get("rgb", list(defaults.rgb)), source, f"{what} rgb"),
    )


# ---- saving ----------------------------------------------------------------------------------
def city_to_document(city: CityMap) -> dict:
    """The swarm-map document of a (valid) CityMap (version 1 if it needs nothing of version 2)."""
    extra = {}
    if city.landmark_ids is not None:
        extra["landmarks"] = [int(i) for i in city.landmark_ids]
    if city.metadata:
        extra["metadata"] = city.metadata
    return {
        "format": FORMAT,
        "version": VERSION if extra else 1,
        "name": city.name,
        "frame": "ENU",
        "units": "m",
        "bounds": [float(v) for v in city.bounds],
        "buildings": [
            {
                "id": b.id,
                "name": b.name,
                "height_m": float(b.height_m),
                "footprint": np.asarray(b.footprint, dtype=float).tolist(),
                "appearance": {
                    k: (list(v) if isinstance(v, tuple) else v)
                    for k, v in vars(b.appearance).items()
                },
            }
            for b in city.buildings
        ],
        "clutter": [
            {
                "kind": c.kind,
                "center": [float(c.center[0]), float(c.center[1])],
                "radius_m": float(c.radius_m),
                "height_m": float(c.height_m),
                "yaw_rad": float(c.yaw_rad),
                "rgb": list(c.rgb),
            }
            for c in city.clutter
        ],
        "route": np.asarray(city.route, dtype=float).tolist(),
        **extra,
    }


def save_map(city: CityMap, path: str | os.PathLike) -> Path:
    """Validate `city` and write it as a swarm-map JSON file (one building / clutter item per
    line)."""
    path = Path(path)
    if path.suffix.lower() != ".json":
        raise fail(str(path), "swarm-map files must end in .json")
    validate_city(city)
    doc = city_to_document(city)
    lines = ["{"]
    for key in ("format", "version", "name", "frame", "units", "bounds"):
        lines.append(f"  {json.dumps(key)}: {json.dumps(doc[key])},")
    for key in ("buildings", "clutter"):
        items = [f"    {json.dumps(item)}" for item in doc[key]]
        lines.append(
            f"  {json.dumps(key)}: [" + ("\n" + ",\n".join(items) + "\n  ]," if items else "],")
        )
    lines.append(
        f'  "route": {json.dumps(doc["route"])}'
        + ("," if "landmarks" in doc or "metadata" in doc else "")
    )
    tail = [key for key in ("landmarks", "metadata") if key in doc]
    for k, key in enumerate(tail):
        lines.append(
            f"  {json.dumps(key)}: {json.dumps(doc[key], sort_keys=True)}"
            + ("," if k < len(tail) - 1 else "")
        )
    lines.append("}")
    tmp = path.with_name(path.name + ".tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        raise fail(str(path), f"cannot write file ({exc})") from None
    return path
