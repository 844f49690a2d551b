"""Importers: calibrated scenes in other layouts to the MVSNet layout read by :func:`read_scene`.

``convert.import_scene(src, out, options)`` detects (or is told) the format, builds a :class:`Scene`
whose views point at the source images (view ids 0..N-1 in the source's image order), writes it
with :func:`write_scene`, and records the source, the options and each view's source image in
``out/import.json``. Object masks beside the images (a ``mask/`` or ``masks/`` folder, as DTU's
IDR layout has: ``mask/010.png`` for ``image/000010.png``, matched as :func:`aarmvs.io.masks.find_mask`
says) are written as ``out/masks/%08d.png`` (nonzero = object), which ``reconstruct`` applies before
fusion. The output folder must be empty or absent, unless ``overwrite``
replaces it (only after the new scene is complete).

Formats: ``idr`` (IDR/NeuS ``cameras_sphere.npz``), ``middlebury`` (``*_par.txt``), ``colmap``
(sparse model, text or binary). Depth ranges and view selection: see :mod:`.common`.
"""
