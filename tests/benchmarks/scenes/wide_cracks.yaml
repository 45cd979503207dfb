# The packaged tower section with wide cracks (1.5-4 mm): at the demo's scale 0.5 (GSD ~0.96 mm)
# they are 2-4 GSD wide, so the width error of issue 7 (<= 10 % where >= 2 GSD) can be measured.
# Same structure, mission and surface as workflows/scenes/tower_section.yaml.
# Units: metres for geometry, millimetres for widths. Azimuth: degrees clockwise from north.
structure:
  type: cylinder
  base_radius_m: 1.75
  height_m: 3.0
  reference: {lat: 32.99, lon: 112.53, alt_m: 150.0}
camera: {sensor_width_mm: 6.17, sensor_height_mm: 4.63, width_px: 2000, height_px: 1500, focal_mm: 4.5}
mission:
  standoff_m: 0.7        # GSD about 0.48 mm/px with this camera
  overlap: 0.6
  vertical_overlap: 0.6
  scheme: vertical
  burst: 3               # three shots per stop; the sharpest is kept
region:            # the part of the surface the mission covers
  azimuth_deg: [0, 60]
  height_m: [0.9, 2.1]
surface:
  seed: 7
  albedo: 0.55
  joints:
    - {height_m: 1.5, width_mm: 6.0}        # horizontal joint between precast segments
  stains: 4
cracks:
  - id: W1
    points: [[8, 1.0], [10, 1.2], [9.5, 1.4], [12, 1.7], [13, 1.95]]
    width_mm: [2.0, 3.0, 4.0, 3.0, 2.0]
  - id: W2
    points: [[25, 1.2], [32, 1.3], [40, 1.25]]
    width_mm: 2.5
  - id: W3
    points: [[45, 1.1], [48, 1.3], [52, 1.35], [55, 1.8]]
    width_mm: [4.0, 3.0, 2.5, 1.5]
