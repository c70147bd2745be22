# ArUco map for clover-stsmc: map frame x right, y top, z up; metres, radians
dictionary: DICT_4X4_250
markers:
  - {id: 1, length_m: 0.33, xyz_m: [0, 1, 0]}
  - {id: 2, length_m: 0.33, xyz_m: [1, 1, 0]}
  - {id: 3, length_m: 0.33, xyz_m: [0, 0, 0]}
  - {id: 4, length_m: 0.33, xyz_m: [1, 0, 0]}
