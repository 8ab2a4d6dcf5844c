"""The numeric and file core every other package stands on.

Errors, atomic file IO, command-line argument types, camera optics, the Fresnel law, the view-falloff
models, a lit sphere's radiance and its rendering through the camera, splines and robust statistics.
Nothing here imports anything of this project outside ``core``; see README "How the code is organised".
"""
__version__ = "0.1.0"
SOFTWARE = f"cdrf-lab {__version__}"
