# Footage that is not ours (`-S camera=perspective`, tests/test_footage.py): a perspective camera 2 m above
# the box centre (34.7 deg field of view) that frames the box and the tops of its walls, over a textured floor.
# Off the optical axis a sphere's silhouette is an ellipse, up to ~9% larger than on the axis and shifted outwards.
defaults:
  - top_down
  - _self_

distance: 2.0
view: 1.25
floor: checker
walls: shown
