image_width: 640
image_height: 480
camera_name: clover4_camera
camera_matrix:
  rows: 3
  cols: 3
  data: [332.48, 0, 320, 0, 333.18, 240, 0, 0, 1]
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
  data: [332.48, 0, 320, 0, 0, 333.18, 240, 0, 0, 0, 1, 0]
