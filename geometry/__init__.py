"""The geometry every layer above shares: structure and camera specs, structures and their surface charts,
structure meshes, camera models, imaging formulas and geodesy. Imports nothing of ours but ``core``."""
