"""Seeing a sequence and its error: colour maps, plots, headless rendering, the viewer and the window.

``colormap``       colour maps in numpy (Turbo, cool-warm, tab20): the scales of ``fields``
``plots``          matplotlib figures: per-frame KG error with the temporal clusters, rate-distortion
``render``         headless rendering in a watched child process (``render_worker``, open3d)
``viewer``         open3d playback (``meshlab-motion view``)
``gui``            the interactive window (polyscope): its state, background jobs, the ``--do`` language

Nothing here is imported by ``import meshlab_motion``; open3d, polyscope and matplotlib are imported only
inside the functions that use them (``deps.require``), so the package imports without them.
"""
