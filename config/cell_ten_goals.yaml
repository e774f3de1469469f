# A goal per robot of config/cell_ten.yaml (metres), each 0.46 to 0.98 mm from its start in a
# direction drawn at random; goals stay more than two robot lengths (3 mm) apart.
#   bd-sim --config config/cell_ten.yaml --goals config/cell_ten_goals.yaml
r1: [-0.447e-3, 0.872e-3]
r2: [4.278e-3, -0.449e-3]
r3: [8.817e-3, 0.421e-3]
r4: [11.990e-3, 0.475e-3]
r5: [15.653e-3, 0.660e-3]
r6: [-0.422e-3, 4.188e-3]
r7: [3.481e-3, 3.331e-3]
r8: [8.026e-3, 4.925e-3]
r9: [11.557e-3, 3.470e-3]
r10: [15.184e-3, 4.543e-3]
