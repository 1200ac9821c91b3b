# The S4G paper's robot protocol: objects dropped on the open table, inside the camera's view, no bin
# walls. The "bin" is the 0.50 x 0.40 m area of the table the objects are dropped onto and must stay in.
# Its far edge, like the walled bin's, is 0.70 m out from the arm: without walls, an object at the far edge
# is left to the hand pointing down, whose reach ends about 0.71 m from the arm's base (docs/benchmarks.md,
# "The open table's losses, traced"). The drop-off tote stands 9 cm farther in x than the walled workcell's,
# which moved it aside for its bin's 0.60 m width; this protocol's trials ran with it here.
table:
  center_xy: [0.3, 0.0]
  size: [1.4, 1.2, 0.04]
bin:
  center_xy: [0.45, 0.0]
  inner_size: [0.50, 0.40]
  wall_height: 0.0
  wall_thickness: 0.01
  floor_thickness: 0.0
  capacity: 15
dropoff_bin:
  # A tote with three release spots along its long side (clearing.DROPOFF_SPOTS): plates bounced out of a
  # 0.26 × 0.22 m bin, and objects all released over the centre of a 0.40 × 0.30 × 0.08 m one piled up
  # and slid off over its walls (docs/benchmarks.md, "Bin clearing": the drop-off tote).
  center_xy: [0.05, -0.41]
  inner_size: [0.56, 0.34]
  wall_height: 0.10
  wall_thickness: 0.01
  floor_thickness: 0.01
  capacity: 30
arm_base_xyz: [0.0, 0.0, 0.0]
camera:
  # Head-like mount above and behind the arm, looking down into the bin (~50° below horizontal).
  position: [-0.15, 0.0, 0.85]
  target: [0.5, 0.0, 0.05]
  intrinsics: {width: 512, height: 424, fx: 365.5, fy: 365.5, cx: 255.5, cy: 211.5}
  depth_range: [0.5, 4.5]
  noise_sigma: 0.003
settle:
  time_step: 0.006
  velocity_threshold: 0.03
  max_time: 6.0
  check_interval: 0.05
  drop_gap: 0.01
  drop_margin: 0.03
  placement_attempts: 20
