# Seed report Table II: 9 m x 9 m map centred on the origin, 3 m x 3 m patches.
# friction: rows listed row 0 (south, smallest y) first, columns west to east.
# Patch index = row * cols + col. Loaded by slip_domain.terrain.TerrainMap.load_default().
x_min: -4.5
y_min: -4.5
patch_size: 3.0
friction:
- [0.1, 0.13349, 0.1]
- [0.09041, 0.1, 0.09041]
- [0.13349, 0.13349, 0.1568]
