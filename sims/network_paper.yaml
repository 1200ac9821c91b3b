# The paper's grasp network (S4G release config). Lengths in metres. Loaded by
# s4g_drake.network.config.load_network_config("paper") into NetworkConfig.
num_points: 25600
sa_centroids: [5120, 1024, 256]
sa_radii: [0.02, 0.08, 0.32]
sa_neighbours: [64, 64, 64]
sa_mlps: [[128, 128, 256], [256, 256, 512], [512, 512, 1024]]
fp_mlps: [[1024, 1024], [512, 512], [256, 256, 256]]
head_mlp: [512, 256, 256, 128]
score_dropout: 0.5
n_classes: 3
width_head: true
loss:
  rotation_weight: 5.0
  translation_weight: 20.0
  score_weight: 1.0
  width_weight: 20.0
  class_weights: [0.5, 1.0, 1.0]
