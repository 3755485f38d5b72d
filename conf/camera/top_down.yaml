# A pinhole camera straight above the box centre; the image borders are the
# walls at floor level. Far away with a narrow field of view, so a sphere's
# silhouette is centred on its projected centre everywhere in the frame.
width: 256
height: 256
distance: 100.0         # metres above the floor: near-orthographic (0.57 deg field of view)
sphere_segments: 32     # visual mesh tessellation (longitude); latitude is half
