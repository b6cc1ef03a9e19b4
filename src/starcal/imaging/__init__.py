"""Night-sky images to star matches: the workflow from raw pixels to a :class:`~starcal.sky.data.SkyMatches`.

It sits above the formats (:mod:`starcal.io.images` reads the pixels, :mod:`starcal.io.corr`
the plate solver's correspondences) and the sky fit it calls between its passes.

- :mod:`.platesolve`: astrometry.net's ``solve-field`` run on each image, its work cached;
- :mod:`.centroids`: each matched star re-measured on the pixels (Gaussian, windowed moments);
- :mod:`.morestars`: the catalogue projected through the fitted model, more stars found;
- :mod:`.matches`: the passes in order (:func:`~.matches.matches_from_images`).
"""
