"""The skill viewer: ``GET /v1/skills/{id}/view`` — one HTML page with its data inline, drawn by a small script.

- :mod:`service.viewer.data` assembles what the page shows from the stored skill (in a compute worker): the
  demonstrations against physical and semantic time with the phase boundaries, the phase timeline with the HSMM's
  duration distributions, the J(N) selection curves, the envelope per axis, the latest planned trajectory with its
  obstacles and the latest simulation report with its tracking error over time — every series thinned to at most
  ``max_points`` samples so that 24 demonstrations × 3000 samples stay light.
- ``static/`` holds ``index.html`` (the template), ``viewer.js`` (plain SVG drawing, no library) and ``viewer.css``,
  served by the app at ``/viewer-assets/`` — nothing from a CDN, the page works offline.
"""
