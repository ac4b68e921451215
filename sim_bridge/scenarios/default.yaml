# Default scenario of MAD-DDQN (Omoniwa, Galkin, Dusparic, IEEE WCL 11(8), 2022), explained key by key in docs/model.md.
#
# Every number the world, the vehicles or the agents use lives here, with its unit and its source in the
# comment after it ("paper" = the letter, "authors' code" = tunjiomoniwa/DMARL, "Zeng" = Zeng, Xu, Zhang,
# IEEE TWC 2019, "Camp" = Camp, Boleng, Davies 2002, "ours" = a choice of this project where all are silent).
# A scenario file of your own names only what it changes; everything else comes from this file.
# Key names carry their unit: _m metres, _s seconds, _mps m/s, _w watts, _dbm, _db, _hz, _deg, _j joules.

area:
  size_x_m: 1000.0              # m, north extent of the square area; paper, table I (1 km^2)
  size_y_m: 1000.0              # m, east extent; paper, table I

uav:
  count: 6                      # UAVs in the fleet (paper evaluates 2 to 12); paper, section IV
  x_min_m: 50.0                 # m, lowest north coordinate a UAV may reach; authors' code
  x_max_m: 950.0                # m; authors' code
  y_min_m: 50.0                 # m; authors' code
  y_max_m: 950.0                # m; authors' code
  h_min_m: 210.0                # m, lowest altitude above ground; authors' code
  h_max_m: 400.0                # m, highest altitude; authors' code
  initial_altitude_m: 210.0     # m, start altitude (x, y uniform in bounds, seeded); SPEC.md (authors start low)

users:
  static_count: 200             # static ground users; paper, section IV
  mobile_count: 200             # Gauss-Markov mobile users; paper, section IV
  hotspot_count: 4              # Gaussian clusters of static users; SPEC.md (authors' code used 4 blocks)
  hotspot_sigma_m: 60.0         # m, standard deviation of a cluster; SPEC.md
  hotspot_share: 0.8            # share of static users in hotspots, the rest uniform background; ours
  hotspot_margin_m: 150.0       # m, cluster centres drawn at least this far from the area edge; ours

mobility:
  alpha: 0.75                   # Gauss-Markov memory (0 = random walk, 1 = straight line); paper cites Camp
  speed_min_mps: 0.0            # m/s, speeds are clipped to [min, max]; paper, table I
  speed_max_mps: 15.0           # m/s, also the upper end of each user's mean speed U[min, max]; paper, table I
  speed_noise_std_mps: 1.5      # m/s, std of the Gaussian speed innovation; ours (Camp leaves it open)
  direction_noise_std_rad: 0.4  # rad, std of the Gaussian direction innovation; ours (Camp leaves it open)

radio:
  carrier_frequency_hz: 2.0e+9  # Hz, sets beta = (c / (4 pi f_c))^2 = -38.46 dB at 1 m; SPEC.md
  path_loss_exponent: 2.0       # alpha of eq. 1, line of sight; paper, table I
  tx_power_dbm: 20.0            # dBm, UAV transmit power (0.1 W); paper, table I
  noise_power_dbm: -130.0       # dBm, receiver noise power; paper, table I
  bandwidth_hz: 1.0e+6          # Hz, channel bandwidth B_w of eq. 2; paper, table I
  sinr_threshold_db: 5.0        # dB, a user is connected only above it; paper, table I

antenna:
  pattern: cone                 # cone (directional main lobe) or omni (the letter's literal model); SPEC.md
  cone_half_angle_deg: 34.265   # deg, main-lobe half-angle: slant range 1.21 h, footprint 0.681 h; authors' code
  side_lobe_gain_db: -.inf      # dB, gain outside the cone (-inf: no signal, no interference); SPEC.md

energy:
  blade_profile_power_w: 79.86  # W, P0 of the rotary-wing model; Zeng, table I
  induced_power_w: 88.63        # W, Pi, induced power in hover; Zeng, table I
  rotor_tip_speed_mps: 120.0    # m/s, U_tip; Zeng, table I
  hover_induced_velocity_mps: 4.03  # m/s, v0, mean rotor induced velocity in hover; Zeng, table I
  fuselage_drag_ratio: 0.6      # d0; Zeng, table I
  air_density_kgpm3: 1.225      # kg/m^3, rho; Zeng, table I
  rotor_solidity: 0.05          # s; Zeng, table I
  rotor_disc_area_m2: 0.503     # m^2, A; Zeng, table I
  climb_power: true             # add weight x climb speed while climbing (false matches the letter); SPEC.md
  weight_n: 20.0                # N, the weight Zeng's constants were derived for (16 kg would dominate); SPEC.md

battery:
  capacity_mah: 16000.0         # mAh, nominal capacity; paper, table I
  nominal_voltage_v: 22.2       # V, 6S pack (16 Ah x 22.2 V = 355.2 Wh = 1.279 MJ); SPEC.md

kinematics:
  model: ideal                  # ideal (no acceleration limit, as the letter) or point_mass; SPEC.md
  max_horizontal_speed_mps: 20.0  # m/s, one 20 m move per 1 s step; SPEC.md from authors' code
  max_vertical_speed_mps: 15.0  # m/s, one 15 m move per 1 s step; SPEC.md from authors' code
  max_acceleration_mps2: 5.0    # m/s^2, used by point_mass only; SPEC.md
  physics_rate_hz: 10.0         # Hz, integration rate shared by the environment and the MAVLink vehicles; SPEC.md
  takeoff_climb_rate_mps: 5.0   # m/s, vertical speed of a take-off; SPEC.md
  landing_descent_rate_mps: 2.0 # m/s, vertical speed of a landing; SPEC.md

episode:
  dt_s: 1.0                     # s, one agent decision per step; SPEC.md from authors' code (dt = 1)
  max_steps: 1500               # steps per episode (truncation); paper, table I
  layout: fresh                 # fresh: users and starts drawn anew each episode, the letter (SPEC.md set-up letter);
                                # fixed: one map and one set of starts from layout_seed in every episode and world,
                                # as in the authors' code (set-up "authors")
  layout_seed: 0                # seed of the fixed layout (used only with layout: fixed); ours

agent:
  horizontal_step_m: 20.0       # m, length of a +-x or +-y move; authors' code
  vertical_step_m: 15.0         # m, length of a +-z move; authors' code
  broadcast_range_m: 500.0      # m, neighbours heard for the cooperative factor of eq. 11; SPEC.md
  energy_scale_j: 500.0         # J, divides the last step's energy in the observation (about [0, 1]); ours
  coop_tie: -1.0                # eq. 11's cooperative term on a tie (no change): -1 SPEC.md (letter); authors' code 0
  neighbourhood_nearest: 0      # eq. 11's neighbourhood: 0 the UAV + all within broadcast_range_m, SPEC.md (letter);
                                # k > 0 the k nearest other UAVs at any range (authors' code: 3)

vehicle:                        # the built-in MAVLink vehicles (uav-sim), behaving like ArduPilot Copter
  home_lat_deg: 53.3438         # deg, latitude of the local origin (area corner); SPEC.md
  home_lon_deg: -6.2546         # deg, longitude of the local origin; SPEC.md
  home_amsl_m: 20.0             # m, ground altitude above mean sea level at home; ours
  controller_timeout_s: 3.0     # s of vehicle time without a controller's message before the failsafe; ours
  controller_failsafe: brake    # brake, rtl or land when the controller is lost in GUIDED; SPEC.md
  low_battery_fraction: 0.15    # share of capacity left that starts RTL, then LAND; ours (ArduPilot BATT_LOW)
  rtl_altitude_m: 210.0         # m, minimum altitude of the flight home; ours (the lowest allowed altitude)
  peer_timeout_s: 5.0           # s of wall time after which a silent client no longer gets telemetry; ours (as ArduPilot SITL)
  lockstep_timeout_s: 1.0       # s of wall time a lockstep step waits for every controller's target; ours
  episode_start: deployed       # deployed: world held until the fleet stands where training starts; or boot; ours
  start_tolerance_m: 1.0        # m, from home x, y at uav.initial_altitude_m, that counts as deployed; ours
  episode_start_timeout_s: 120.0  # s, vehicle time from the first vehicle deployed to a start without the rest; ours
  max_peers: 32                 # clients a vehicle streams to at once (newcomers get answers only); ours
  signature_memory_frames: 65536  # signed frames the fleet remembers to refuse a replay on another vehicle; ours
  velocity_timeout_s: 3.0       # s, vehicle time a velocity target is flown without a new one; ours (ArduPilot GUIDED)
  log_interval_s: 10.0          # s of wall time between two log lines of one kind of bad input (all are counted); ours
  heading_min_speed_mps: 0.1    # m/s, ground speed above which the vehicle turns to face its travel; ours (ArduPilot WP_YAW_BEHAVIOR 2)
  battery_cells: 6              # cells in series reported in BATTERY_STATUS (a 6S pack, as battery.nominal_voltage_v); SPEC.md
  full_throttle_power_w: 400.0  # W, propulsion power shown as 100 % throttle in VFR_HUD; ours (about 2.3 x hover)
  gps_fix_type: 3               # GPS_FIX_TYPE in GPS_RAW_INT (3: 3-D fix); ours (a healthy GPS, as ArduPilot SITL)
  gps_hdop: 0.8                 # horizontal dilution of precision (unitless) in GPS_RAW_INT; ours (typical open sky)
  gps_vdop: 1.2                 # vertical dilution of precision (unitless) in GPS_RAW_INT; ours (typical open sky)
  gps_satellites: 12            # satellites visible in GPS_RAW_INT; ours (typical open sky)
  firmware_version: 4.5.0       # ArduCopter version reported in AUTOPILOT_VERSION (official release); ours
  heartbeat_interval_s: 1.0     # s, default HEARTBEAT interval (SET_MESSAGE_INTERVAL changes it); SPEC.md (ArduPilot 1 Hz)
  position_interval_s: 0.1      # s, default GLOBAL_POSITION_INT and LOCAL_POSITION_NED interval; SPEC.md
  attitude_interval_s: 0.1      # s, default ATTITUDE interval; SPEC.md
  vfr_hud_interval_s: 0.25      # s, default VFR_HUD interval; SPEC.md
  sys_status_interval_s: 0.5    # s, default SYS_STATUS interval; SPEC.md
  battery_status_interval_s: 0.5  # s, default BATTERY_STATUS interval; SPEC.md
  gps_raw_interval_s: 0.5       # s, default GPS_RAW_INT interval; SPEC.md
  extended_sys_state_interval_s: 1.0  # s, default EXTENDED_SYS_STATE interval; SPEC.md
