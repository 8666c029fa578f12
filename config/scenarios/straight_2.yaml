# SEO.md §9: 100 m straight road, 2 static obstacle(s) in the final third, 35–45 km/h.
name: straight_2
seed: 2
road_length_m: 100
road_width_m: 10.5
lanes: 3
obstacles: 2
speed_min_kmh: 35
speed_max_kmh: 45
