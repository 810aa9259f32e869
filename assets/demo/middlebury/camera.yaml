fx: 994.97775
fy: 994.97775
cx: 311.193
cy: 254.87675
baseline: 0.193001
width: 741
height: 500
depth_unit: m
