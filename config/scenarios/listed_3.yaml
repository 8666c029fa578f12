# Three listed obstacles across the right two lanes, one of them larger; the way through is the left lane.
name: listed_3
seed: 0
road_length_m: 100
road_width_m: 10.5
lanes: 3
obstacles:
  - {x_m: 68.0, y_m: -1.6}   # 5 m from y* = +3.4 m: inside both bodies' way (|y*| <= 3.65 m in sim, 3.55 m in highway-env)
  - {x_m: 78.0, y_m: -3.5}
  - {x_m: 90.0, y_m: -2.0, radius_m: 0.9}
speed_min_kmh: 35
speed_max_kmh: 45
