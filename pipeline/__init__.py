"""Visual de-animation of spheres: the library behind the DVC stages."""
