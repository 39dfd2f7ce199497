"""LunarNav synthetic Moon: cratered terrain, Hapke-shaded imagery, rover lidar and stereo.

Modules (each with one job):
- ``sfd``: crater size-frequency distribution fitted to real counts; ``craters``: crater/boulder morphology and
  stamping; ``fractal``: fBm fields; ``terrain``: TerrainConfig, Terrain, make_terrain, add_crater.
- ``reflectance``: hapke, lambert, lunar_lambert; ``render``: sun vector, normals, cast_shadows, render_ortho;
  ``shading``: per-point shading for perspective views; ``detail``: sub-DEM procedural surface detail.
- ``orbital``: NAC-like sensor model and orbital products; ``descent``: LCAM-like descent camera;
  ``raycast``: exact height-field ray casting along vertical half-planes; ``rover``: lidar_scan, stereo_pair.
- ``site``, ``traverse``, ``datasets``: the ``python -m sim`` commands; ``io``: atomic file writers;
  ``realism``, ``gallery``: evidence and pictures for docs/.
"""
