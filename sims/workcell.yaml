# The reference workcell. Lengths in metres. Loaded by s4g_drake.world.config.load_workcell_config
# into WorkcellConfig; any field left out keeps its default.
table:
  center_xy: [0.3, 0.0]
  size: [1.4, 1.2, 0.04]
bin:
  # A Euro tote's 0.60 x 0.40 m floor, its long side across the arm, within the reach of a hand pointing
  # down: ten household objects cover 28 % of it; 6 cm walls leave room for side grasps.
  center_xy: [0.5, 0.0]
  inner_size: [0.40, 0.60]
  wall_height: 0.06
  wall_thickness: 0.01
  floor_thickness: 0.01
  capacity: 15
dropoff_bin:
  # A tote with three release spots along its long side (clearing.DROPOFF_SPOTS): plates bounced out of a
  # 0.26 × 0.22 m bin, and objects all released over the centre of a 0.40 × 0.30 × 0.08 m one piled up
  # and slid off over its walls (docs/benchmarks.md, "Bin clearing": the drop-off tote).
  center_xy: [-0.04, -0.41]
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
