"""What the first-facade ray cast's twins agree on (eqs 18-19): how a ray that starts inside a
building is answered.

Its own module, imported by the numpy reference (agent/facade_index.py) and by the compiled kernel
(agent/facade_kernels.py), so neither imports the other.
"""

from __future__ import annotations

# inside rules of the compiled cast_rays: none (no test), back face (the first hit of an unlimited
# ray is a facade's back: BruteForceFacadeIndex), parity (crossings from the grid cell's reference
# point: GridFacadeIndex)
INSIDE_NONE, INSIDE_BACK_FACE, INSIDE_PARITY = 0, 1, 2
