# A short drive for the replay reference (tests/data/drive/): 40 m, two obstacles in the final third.
# Camera noise off so the recorded frames compress well.
name: short_drive
seed: 5
road_length_m: 40.0
obstacles: 2
camera: {noise_std: 0.0}
