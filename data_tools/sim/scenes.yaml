# LunarSeg-sim scene presets (docs/simulator.md). Copy this file, change what you need and pass
# it with `luseg simulate --config my.yaml`: your file is deep-merged over this one, so it only needs the keys
# you change. Ranges are [low, high] and are sampled uniformly per terrain from the terrain's own seed.
#
# A scene family = one `illumination` block + one `surface` block (+ its own overrides under `families`).

defaults:
  camera:                     # LESS `front_center_custom` (docs/simulator.md#camera): 640x480, 90 deg horizontal FOV
    width: 640
    height: 480
    hfov_deg: 90.0
    height_m: 1.5             # camera centre above the rover origin (on the ground)
    forward_m: 1.0            # camera 1 m ahead of the rover origin
  terrain:
    size: 2048                # fine tile, texels per side (2048 x 2.5 cm = 51.2 m)
    texel_m: 0.025
    coarse_size: 1024         # far-field tile (1024 x 0.25 m = 256 m) so the fine tile edge is no horizon
    coarse_texel_m: 0.25
    crossover_m: 2.0          # wavelength where the fBm moves from the coarse to the fine tile
    edge_taper_m: 1.6         # fine-only detail fades out over this band at the fine tile edge
    hurst: [0.7, 0.8]         # fBm Hurst exponent H (docs/simulator.md#terrain)
    nu_1m: [0.02, 0.03]       # RMS height difference at 1 m lag, metres
    albedo: [0.08, 0.16]      # normal albedo of the regolith (maria ~0.07-0.10, highlands ~0.11-0.20)
    albedo_noise: 0.07        # relative multi-scale albedo variation
    detail_m: 0.00625         # texel of the tiled sub-texel detail texture for the near field
  craters:
    trask_scale: 0.3          # x Trask equilibrium N(>D) = 0.0794 D^-2 m^-2 (docs/simulator.md#craters)
    diameter_m: [0.5, 8.0]
    large_count: [0, 0]       # extra large craters placed ahead of the rover
    large_diameter_m: [5.0, 20.0]
    view_count: [6, 10]       # extra craters placed in the camera's view (obstacle pixels per frame)
    view_diameter_m: [0.8, 3.0]
    large_fresh_fraction: 0.5 # share of the large craters that are fresh (sharp rims, shadowed bowls)
    fresh_fraction: 0.1       # share of fresh craters (sigma/D < 0.03); the rest are diffused (docs/simulator.md#craters)
    degraded_sigma: [0.06, 0.3]
    fresh_depth_ratio: [0.10, 0.15]   # rim-to-floor d/D of small fresh craters (Stopar 2017)
    ellipticity: [0.85, 1.0]  # minor/major axis ratio
    rim_jitter: 0.04          # relative amplitude of the rim-radius harmonics (k = 2..5)
    ejecta_albedo: 0.25       # fresh craters: albedo x (1 + this) near the rim, fading out by ~3 R
  rocks:
    model: viper              # viper | haworth | intercrater | golombek (docs/simulator.md#rocks)
    golombek_k: 0.03          # total rock area fraction, golombek model only
    density_scale: 1.0
    diameter_m: [0.05, 1.0]
    view_count: [35, 60]      # extra rocks placed in the camera's view
    view_diameter_m: [0.2, 1.0]
    view_slope: 1.6           # cumulative power-law slope of the view rocks' diameters (flatter = bigger)
    ejecta_clusters: 0        # fresh craters that get a rock cluster on their ejecta (largest fresh first)
    ejecta_rocks_per_m2: 0.5
    height_ratio: [0.3, 0.6]  # exposed height / diameter (before burial)
    burial: [0.1, 0.4]        # fraction of the height sunk below the lowest ground under the footprint
    axis_ratio: [0.6, 0.95]   # b / a of the outline
    albedo_factor: [1.2, 1.8] # rocks are less space-weathered than the soil
    corridor_m: 1.2           # no rock taller than 0.5 m this close to the rover path
  trajectory:
    speed_mps: 1.0
    capture_hz: 10.0
    frames_per_terrain: 64
    start_x_m: 4.0            # rover starts this far inside the fine tile, driving into it
    heading_deg: [-15.0, 15.0]
    yaw_rate_deg_s: [-6.0, 6.0]
    tilt_jitter_deg: 0.3      # suspension jitter on top of the slope-following pitch/roll
    max_pitch_deg: 2.0
    max_roll_deg: 2.0
  sun:
    elevation_deg: [25.0, 60.0]
    azimuth_from_heading_deg: [50.0, 310.0]   # keeps the sun out of the 90 deg view
    min_lit_fraction: 0.5     # re-draw the sun (up to 8 times) when less of the view is lit (docs/simulator.md#illumination)
  render:
    r_min_m: 0.8               # nothing taller than the corridor rule allows stands closer to the camera
    r_fine_max_m: 45.0
    dr_min_m: 0.0125          # half a texel
    dr_max_m: 0.15            # caps the range step so small rocks are not stepped over (docs/simulator.md#rendering)
    far_growth: 0.012         # relative range step on the far-field tile
    far_range_m: 5000.0       # one last sample: the mean plane, so the horizon is always closed
  photometry:
    model: lunar_lambert      # lunar_lambert | hapke
    opposition_b0: 0.5        # shadow-hiding surge amplitude (applied to both models)
    opposition_h: 0.07
    fill: 0.02                # interreflection from lit terrain, fraction of direct (docs/simulator.md#illumination)
    penumbra: true            # sun disc (0.53 deg) softening of shadow edges
    hapke: {w: 0.32357, b: 0.23955, c: 0.30452, bs0: 1.80238, hs: 0.07145, phi: 0.3, theta_bar_deg: 23.4}
  sensor:
    exposure: auto            # auto | fixed
    target: 0.18              # linear level of the median lit regolith (~118 DN after sRGB)
    ev_range: 1.0             # auto-exposure may move this many EV away from the reference exposure
    exposure_bias_ev: 0.0
    white_balance: [1.0, 0.97, 0.92]
    white_balance_jitter: 0.03
    psf_sigma_px: 0.5
    vignetting: 0.3           # relative fall-off at the image corner
    shot_noise: 0.00025       # a: variance per unit signal (1 / full well)
    read_noise: 0.00075       # b: read noise std in full-scale units
    prnu: 0.005
    row_noise: 0.002
  labels:
    clearance_m: 0.10         # h_pos = d_neg (docs/simulator.md#labels); `--clearance-m` overrides
  mix: {LR: 1650, LF: 1270, HR: 1144, HF: 812}                 # paper's scene proportions
  splits: {train: 3085, validation: 1028, test: 1030}          # paper's split proportions

illumination:
  high:
    sun: {elevation_deg: [25.0, 60.0]}
  low:
    sun: {elevation_deg: [3.0, 15.0]}

surface:
  flat: {}                    # the defaults above are the flat family
  rough:
    terrain: {nu_1m: [0.05, 0.09], hurst: [0.75, 0.85]}
    craters:
      trask_scale: 0.6
      diameter_m: [0.5, 10.0]
      large_count: [1, 2]
      large_diameter_m: [4.0, 10.0]
      view_count: [4, 8]
      view_diameter_m: [1.0, 4.0]
      fresh_fraction: 0.2
    rocks:
      model: haworth
      diameter_m: [0.06, 2.0]
      view_count: [50, 90]
      view_diameter_m: [0.25, 1.6]
      ejecta_clusters: 2
    trajectory: {max_pitch_deg: 10.0, max_roll_deg: 8.0, tilt_jitter_deg: 0.6}

families:
  HF: {illumination: high, surface: flat}
  HR: {illumination: high, surface: rough}
  LF: {illumination: low, surface: flat}
  LR: {illumination: low, surface: rough}
