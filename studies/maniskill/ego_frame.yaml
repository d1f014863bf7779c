# Lever: the cloud and the target in the TCP's frame (origin at extra/tcp_pose, axes turned with its heading,
# which is the robot root's); the actions stay as pd_ee_delta_pos takes them, in the root's axes
model:
  init_args:
    reference_frame:
      class_path: EndEffectorFrame
      init_args: {rotation: yaw, target_dims: 3}
