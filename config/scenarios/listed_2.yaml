# Obstacles listed explicitly (x along the road from the start, y left of the centre line), as a user
# writes a scenario; the way through is the left edge (y* = +3.65 m here, +4.3 m on highway-env's road).
name: listed_2
seed: 0
road_length_m: 100
road_width_m: 10.5
lanes: 3
obstacles:
  - {x_m: 72.0, y_m: -1.5}
  - {x_m: 86.0, y_m: -3.0}
speed_min_kmh: 35
speed_max_kmh: 45
