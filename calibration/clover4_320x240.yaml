image_width: 320
image_height: 240
camera_name: clover4_camera
camera_matrix:
  rows: 3
  cols: 3
  data: [166.24, 0, 160, 0, 166.59, 120, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 8
  data: [0.21536, -0.11747, -0.000306, -0.000109, -0.004537, 0.57309, -0.12757, -0.02861]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [166.24, 0, 160, 0, 0, 166.59, 120, 0, 0, 0, 1, 0]
