# A stereo rig 1 m from the south face of a bridge pier (2.0 m x 1.2 m, 4 m high), four cracks.
# towerscan simulate-rig workflows/scenes/rig_wall.yaml -o DATA/  (left/, right/, rig.yaml, calibration/, truth)
# Crack points on a box are [face, u_m, h_m]: u from the face's left edge seen from outside.
structure:
  type: box
  width_m: 2.0
  depth_m: 1.2
  height_m: 4.0
  reference: {lat: 47.37, lon: 8.54, alt_m: 410.0}
surface:
  seed: 23
  albedo: 0.6
  stains: 3
  marks:
    - {kind: rain, points: [[south, 0.62, 1.75], [south, 0.64, 1.25]], width_mm: 14.0, albedo_factor: 0.85}
cracks:
  - id: R1
    points: [[south, 0.80, 1.20], [south, 0.86, 1.35], [south, 0.84, 1.50], [south, 0.92, 1.68]]
    width_mm: [3.0, 2.2, 1.4, 0.6]
  - id: R2
    points: [[south, 1.05, 1.58], [south, 1.20, 1.62], [south, 1.38, 1.60]]
    width_mm: 0.8
  - id: R3
    points: [[south, 1.15, 1.25], [south, 1.22, 1.38], [south, 1.30, 1.45]]
    width_mm: [0.5, 0.4, 0.3]
  - id: R4
    points: [[south, 0.72, 1.72], [south, 0.90, 1.80], [south, 1.10, 1.86]]
    width_mm: [1.2, 0.9, 0.5]
simulation:
  noise_sigma: 0.008
  jpeg_quality: 92
rig:
  baseline_m: 0.2
  toe_in_deg: 5.0          # the axes cross about 2.3 m out
  distance_m: 1.0          # GSD about 0.36 mm/px across the axis at full size
  tilt_deg: 15.0
  camera: {sensor_width_mm: 7.4, sensor_height_mm: 5.55, width_px: 2592, height_px: 1944, focal_mm: 8.0}
  target: [south, 1.0, 1.5]
  board: {cols: 9, rows: 6, square_mm: 25.0}
  board_poses: 16
