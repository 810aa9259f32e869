fx: 541.14
fy: 541.14
cx: 320.0
cy: 240.0
baseline: 0.0650206
width: 640
height: 480
depth_unit: m
