"""The mission simulator, one job per module (the command itself is ``simulator.simulate``).

A client of :mod:`geometry` (the structures' surface charts and meshes, the camera models);
no production module imports it.

- ``raycast``: first hits of camera rays on the structure's mesh (Embree through open3d);
- ``coverage``: exact box-filtered coverage of straight bands (cracks, joints, lines);
- ``noise``: seeded multi-octave value noise on the surface, filtered by the pixel footprint;
- ``concrete``: the concrete's albedo (noise, aggregate, pores, formwork, joints, stains);
- ``cracks``: crack paths from the scene (meander, branches), truth polylines, a random generator;
- ``render``: one view: rays, hits, footprints, albedo, cracks, sun shading;
- ``sensor``: exposure, motion blur, vignetting, noise, tone curve, JPEG;
- ``exif``, ``flightlog``, ``truth``, ``tiles``, ``video``, ``scene``: the files around the images.
"""
