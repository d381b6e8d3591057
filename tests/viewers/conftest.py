"""Viewer tests run off-screen: EGL with Mesa's software renderer, no display needed."""
import os

# Before VTK makes its first render window: skip the X probe (there is no display here).
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
