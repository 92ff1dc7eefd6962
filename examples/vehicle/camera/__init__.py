"""The synthetic front camera: geometry and intrinsics (:mod:`.geometry`), domain-randomised appearance
(:mod:`.appearance`), scenes and their world polygons (:mod:`.scene`), the OpenCV painter (:mod:`.painter`), the
batched :class:`~.renderer.Camera` and a montage of sample frames (:mod:`.montage`,
``python -m examples.vehicle.camera --montage PATH``)."""
