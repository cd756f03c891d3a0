"""The Foxglove layout of a run: a 3D panel, one Image panel per robot, a plot of the position
errors, the log.

``deploy/foxglove/swarm_layout.json`` is ``swarm_layout(5)`` (the default swarm); every run folder
gets ``foxglove_layout.json`` for its own number of robots. Import either in Foxglove (Layouts ->
Import).
"""

from __future__ import annotations

from pathlib import Path

import foxglove.layouts as fl

from deploy.viewer.colours import robot_colour_hex
from deploy.viewer.scene import (
    FRAME_MAP,
    TOPIC_BUILDINGS,
    TOPIC_COVARIANCE,
    TOPIC_ESTIMATES_SCENE,
    TOPIC_GRAPH,
    TOPIC_LOG,
    TOPIC_PARTICLES,
    TOPIC_POSITION_ERROR,
    estimate_topic,
    image_topic,
)

SHIPPED_LAYOUT = Path(__file__).resolve().parents[1] / "foxglove" / "swarm_layout.json"
SHIPPED_LAYOUT_ROBOTS = 5


def swarm_layout(n_robots: int) -> fl.Layout:
    scene_topics = {
        topic: fl.BaseRendererSceneUpdateTopicSettings(visible=True)
        for topic in (TOPIC_BUILDINGS, TOPIC_ESTIMATES_SCENE, TOPIC_COVARIANCE, TOPIC_GRAPH)
    }
    scene_topics[TOPIC_PARTICLES] = fl.BaseRendererPointCloudTopicSettings(
        visible=True, point_size=3.0, color_mode="flat", flat_color=robot_colour_hex(0)
    )
    scene_topics.update(
        {
            estimate_topic(i): fl.BaseRendererPoseTopicSettings(visible=False)
            for i in range(n_robots)
        }
    )  # /scene/estimates draws them in the robot colours
    three_d = fl.ThreeDeePanel(
        title="city, robots, estimates",
        config=fl.ThreeDeeConfig(
            follow_tf=FRAME_MAP,
            fixed_frame=FRAME_MAP,
            enu_frame_id=FRAME_MAP,
            topics=scene_topics,
            camera_state=fl.ThreeDeeCameraState(
                distance=160.0,
                perspective=True,
                phi=45.0,
                target=(60.0, 50.0, 0.0),
                theta_offset=0.0,
            ),
        ),
    )
    images = fl.SplitContainer(
        direction="row",
        items=[
            fl.SplitItem(
                content=fl.ImagePanel(
                    title=f"robot {i} camera",
                    config=fl.ImageConfig(
                        image_mode=fl.ImageModeConfig(image_topic=image_topic(i))
                    ),
                )
            )
            for i in range(n_robots)
        ],
    )
    errors = fl.PlotPanel(
        title="position error [m]",
        config=fl.PlotConfig(
            show_legend=True,
            min_y_value=0.0,
            paths=[
                fl.PlotSeries(
                    value=f"{TOPIC_POSITION_ERROR}.errors_m[{i}]",
                    label=f"R{i}",
                    color=robot_colour_hex(i),
                    enabled=True,
                )
                for i in range(n_robots)
            ],
        ),
    )
    log = fl.LogPanel(
        title="link events and status", config=fl.LogConfig(topic_to_render=TOPIC_LOG)
    )
    right = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(proportion=1, content=images),
            fl.SplitItem(proportion=2, content=errors),
            fl.SplitItem(proportion=1, content=log),
        ],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=3, content=three_d),
                fl.SplitItem(proportion=2, content=right),
            ],
        )
    )


def write_layout(path: str | Path, n_robots: int) -> Path:
    path = Path(path)
    path.write_text(swarm_layout(n_robots).to_json() + "\n", encoding="utf-8")
    return path


if __name__ == "__main__":  # python -m deploy.viewer.layout: remake the shipped layout
    print(write_layout(SHIPPED_LAYOUT, SHIPPED_LAYOUT_ROBOTS))
