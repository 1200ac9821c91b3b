# A smaller grasp network sized for training on a 2-core CPU: the paper's
# architecture (same radii and depth) on 8192-point clouds, centroid counts
# divided by 2.5 to 3.2, 32 neighbours, every MLP width quartered.
# Loaded by s4g_drake.network.config.load_network_config("cpu").
num_points: 8192
sa_centroids: [2048, 512, 128]
sa_radii: [0.02, 0.08, 0.32]
sa_neighbours: [32, 32, 32]
sa_mlps: [[32, 32, 64], [64, 64, 128], [128, 128, 256]]
fp_mlps: [[256, 256], [128, 128], [64, 64, 64]]
head_mlp: [128, 64, 64, 32]
score_dropout: 0.5
n_classes: 3
width_head: true
loss:
  rotation_weight: 5.0
  translation_weight: 20.0
  score_weight: 1.0
  width_weight: 20.0
  class_weights: [0.5, 1.0, 1.0]
