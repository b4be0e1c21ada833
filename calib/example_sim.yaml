parameters:
  eye_on_hand: false
  robot_base_frame: px150/base_link
  tracking_base_frame: camera_color_optical_frame
transformation:
  qw: 0.0078280150
  qx: -0.6972933190
  qy: 0.7167399501
  qz: -0.0021432470
  x: 0.2006635594
  y: 0.0127846483
  z: 0.5871089876
