# The vehicle side: a Zenoh router hosted by the launcher, every service a client of it on loopback.
# `flsight up deploy/vehicle.yaml` starts what is enabled here; `flsight demo` uses this file too
# (overriding the bridge's source with the scenario it plays).
vehicle_id: auv1

zenoh:
  router:
    mode: router
    listen: ["tcp/127.0.0.1:7447"]
  services:
    mode: client
    # connect: defaults to the router's listen endpoints

restart_backoff_s: [0.2, 10.0]

services:
  sensor_bridge:
    enabled: true
    settings:
      source: sim
      scenario: survey
      rate: realtime
  navigation:
    enabled: true
    settings:
      hold_max_s: 0.5
      publish_now: true   # each ping's state at once, extrapolated, then the interpolated correction
      state_path: out/vehicle/nav.sqlite   # dead-reckoned state: a restart within the dive resumes from it
      navigator:
        dvl_lever_arm_m: [0.0, 0.0, 0.0]
  obstacle_tracker:
    enabled: true
    settings:
      sonar_lever_arm_m: [0.0, 0.0, 0.0]   # sonar in the body frame (FRD, m); tilt comes with each frame
      tracker:
        corridor:   # alerts on: the box a 2 m x 0.3 m survey AUV sweeps, with 1 m of clearance all round
          width_m: 2.3                  # 0.3 m beam + 2 x 1 m
          depth_band_m: [-1.15, 1.15]   # 0.3 m high + 2 x 1 m, about the body origin (positive down)
          reach_m: 2.0                  # 1 m of hull ahead of the body origin + 1 m
          horizon_s: 20.0               # a 40 m sonar's reach at 2 m/s; an alert names its track, and
                                        # says when and how close the track passes (closest approach)
  seafloor_mapper:
    enabled: true
    settings:
      db_path: out/vehicle/map.sqlite      # on a vehicle: a persistent data disk (deploy/README.md)
      commit_every_lines: 1    # each scan line durable, then published, at once (an fsync a line: ms)
      new_dive: continue   # each `flsight up` is a dive; continue the map of the dives before, or: new
      sonar_lever_arm_m: [0.0, 0.0, 0.0]
      cell_size_m: auto   # grid from the sonar's footprint: 0.05 m DIDSON in the basin, 0.68 m Reson 8101 at 10 m
      compiled_kernel: false   # true: numba kernel, 2.4x faster (pip install 'flsight[fast]'; compiles at start)
      max_coast_sigma_m: 0.25      # no points from a ping coasting this far: triggers within 0.5 m at 2σ (issue 18)
      max_altitude_sigma_m: 0.05   # nor on an altitude this unsure: heights within 0.1 m at 2σ (issue 15)
  detection_trigger:
    enabled: true
    settings:
      db_path: out/vehicle/triggers.sqlite
      look_each_line: true     # raise an object at the scan line that confirms it (a window of the map)
      map_db_path: out/vehicle/map.sqlite   # the mapper's: a restarted trigger rebuilds its grid from it
      max_coast_sigma_m: 0.25      # the mapper's limits: a line of a ping beyond them places no trigger
      max_altitude_sigma_m: 0.05
      new_dive: continue   # objects triggered in earlier dives are known, never raised again; or: new
      scenario:
        operators: [operator]   # identities whose acknowledge/veto/abort count (topside: the operator login)
      # every command on cmd/operator comes from this identity (the router admits only it there, with the
      # operator's certificate); one naming anyone else is refused and counted
      operator_identity: operator

# >>> topside link ------------------------------------------------------------------------------------
# A vehicle a topside watches: replace the `zenoh:` block above with this one, uncommented (delete the
# leading "# " of each line). Certificates and passwords: `flsight certs --out /etc/flsight/certs
# --vehicle-id auv1 --host auv1=<name or IP the topside dials>` (deploy/README.md). The router then
# admits: the services below (TCP on loopback, user `vehicle`), and topside clients over mutual TLS whose
# certificate this deployment's CA signed: a watcher's or the operator's certificate, logged in as
# `watcher` (watch only) or `operator` (watch; with the operator's certificate also publish
# flsight/auv1/cmd/operator); every other publication from topside is refused.
# zenoh:
#   router:
#     mode: router
#     # loopback for the services, TLS for the topside on the tether's address only (put the vehicle's
#     # own for 192.168.2.2; never 0.0.0.0: deploy/README.md, with the firewall rule for the port)
#     listen: ["tcp/127.0.0.1:7447", "tls/192.168.2.2:7448"]
#     security:
#       tls:
#         root_ca_certificate: /etc/flsight/certs/ca.pem
#         certificate: /etc/flsight/certs/vehicle-auv1.pem
#         private_key: /etc/flsight/certs/vehicle-auv1-key.pem
#         # handshake_timeout_ms: 300000   # long on purpose (security.TlsSettings): zenoh pauses its TLS
#         # accept_timeout_ms: 5000        # accept loop 100 ms after each failed handshake
#       users_file: /etc/flsight/certs/users.txt
#       access_control:
#         vehicle_id: auv1
#         local_interfaces: ["lo"]
#     # what goes to topside never holds up the vehicle: drop rather than block on TLS links, and thin
#     # the sonar stream for a slow link (services.common.config.TopsideLinkSettings); the tracker's
#     # outputs are small and go whole, so every frame that reaches topside has its detections
#     topside_link:
#       never_block: true
#       sonar_frame_hz: 2.0
#   services:
#     mode: client
#     connect: ["tcp/127.0.0.1:7447"]   # loopback only, never the TLS listener
#     security:
#       credentials: {user: vehicle, password_file: /etc/flsight/certs/vehicle.password}
# <<< topside link ------------------------------------------------------------------------------------
  ros2_bridge:
    enabled: false   # true: flsight's topics as ROS 2 CDR on Zenoh (services/ros2_bridge/service.py)
    settings:
      layout: ros2dds      # zenoh-bridge-ros2dds's keys (ros2/<topic>); rmw_zenoh: rmw_zenoh_cpp's
      namespace: ros2      # ros2dds: the key prefix (never empty: /flsight/... would be the bus's keys)
      domain_id: 0         # rmw_zenoh: ROS_DOMAIN_ID
      outbound: true
      inbound: false       # true: a ROS 2 driver's sonar, DVL and IMU onto the bus (sensor_bridge off then)
      inbound_sonar: /sonar/image   # marine_acoustic_msgs/ProjectedSonarImage
      inbound_dvl: /dvl             # marine_acoustic_msgs/Dvl
      inbound_imu: /imu             # sensor_msgs/Imu (base_link's orientation in ENU, REP-103)
      sonar_scale: vendor  # the driver's sample scale: ProjectedSonarImage does not say (linear, log_db)
      sonar_tilt_deg: 0.0  # the sonar's mount tilt, down positive: the message has none
