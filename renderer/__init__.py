"""hiviz renderer: scenes, cameras, images, and the Python face of the compiled core.

The compiled module is private (`renderer._core`) and imported lazily, so the parts of the
renderer that the API shares (scene arrays, camera paths) import without it.
"""
