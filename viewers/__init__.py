"""viewers: look at a scene and its weather in 3D before rendering a video (pyvista).

    geoweather view synthetic:street --fog-visibility-m 60          a window (needs a display)
    geoweather view synthetic:street --fog --camera-index 12 --screenshot fog.png

viewers imports geoweather, never the reverse. Weathers are seen through the duck-typed preview
protocol in `viewers.preview` (a layer's optional `preview(t)` and `preview_controls()`).
Importing this package loads no VTK: `viewers.app` (the window) and `viewers.meshes` do.
"""
