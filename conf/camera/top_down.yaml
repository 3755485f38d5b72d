# A pinhole camera straight above the box centre; the image borders are the
# walls at floor level. Far away with a narrow field of view, so a sphere's
# silhouette is centred on its projected centre everywhere in the frame.
width: 256
height: 256
distance: 100.0         # metres above the floor: near-orthographic (0.57 deg field of view)
view: null              # metres of floor across the image width; null: the box (its walls on the borders)
floor: plain            # what the renderer draws under the spheres: plain (nothing: white) | checker
walls: hidden           # hidden | shown (grey)
sphere_segments: 32     # visual mesh tessellation (longitude); latitude is half
