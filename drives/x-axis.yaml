# X axis of a small machining centre: a 0.3 N*m/A feed-drive DC motor on a ball screw.
name: x-axis
node_id: 1
motor:
  R: 0.9 ohm
  L: 6.5 mH
  kE: 0.3 V*s/rad
  kM: 0.3 Nm/A
  J: 1.5e-3 kg*m^2        # rotor plus reduced screw and table
  kfr: 0.3e-3 N*m*s/rad
nominal:
  speed: 150 rad/s
  voltage: 60 V
step: 1 ms                # telemetry and judging step T; 0.15 L/R = 1.08 ms
accuracy:                 # relative accuracy h of each channel (eq. 8)
  current: 0.01
  speed: 0.01
  position: 0.005
criterion:
  # Chosen by `dcdiag-daemon calibrate`: the least c_run of 500 serviceable runs (0.5032) less a
  # 10 % margin; 10 s runs, seed 0; the eq. 19 value at w*/w^ = 1.112. See docs/detection.md.
  gamma: 0.452
  omega_min: 8 rad/s      # below this the drive counts as at rest
limits:
  current: 12 A
  voltage: 65 V
  speed: 190 rad/s
frames:
  dbc: dcdiag.dbc
  current: TPDO2.CurrentActual
  speed: TPDO1.VelocityActual
  position: TPDO1.PositionActual
  planned_speed: TPDO2.VelocityDemand
  voltage: TPDO2.VoltageActual
  sync: true
trajectory: cnc
