# A tower no shipped model trained on (surface seed 29, its own radius, region, joint and cracks):
# the end-to-end check on a scene not seen in training (bench_demo.py --scene). At the demo's
# scale 0.5 the GSD is about 0.96 mm, so U4 (0.6 mm) is below resolution and not required.
# Units: metres for geometry, millimetres for widths. Azimuth: degrees clockwise from north.
structure:
  type: cylinder
  base_radius_m: 2.0
  height_m: 3.5
  reference: {lat: 53.55, lon: 9.99, alt_m: 20.0}
camera: {sensor_width_mm: 6.17, sensor_height_mm: 4.63, width_px: 2000, height_px: 1500, focal_mm: 4.5}
mission:
  standoff_m: 0.7
  overlap: 0.6
  vertical_overlap: 0.6
  scheme: vertical
  burst: 1
region:
  azimuth_deg: [100, 160]
  height_m: [0.8, 2.2]
surface:
  seed: 29
  albedo: 0.5
  joints:
    - {height_m: 1.3, width_mm: 6.0}
  stains: 5
cracks:
  - id: U1
    points: [[104, 0.95], [106, 1.15], [109, 1.45], [111, 1.85], [113, 2.05]]
    width_mm: [1.0, 1.6, 2.0, 1.4, 0.9]
  - id: U2
    points: [[120, 1.32], [126, 1.335], [133, 1.315]]  # runs along the joint
    width_mm: 1.2
  - id: U3
    points: [[140, 1.0], [141, 1.4], [139.5, 1.75], [142, 2.05]]
    width_mm: [2.5, 2.0, 1.5, 1.1]
  - id: U4
    points: [[148, 1.1], [152, 1.25], [156, 1.2]]
    width_mm: 0.6
