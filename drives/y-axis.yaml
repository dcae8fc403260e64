# Y axis of a gantry: a mid-size 0.55 N*m/A feed-drive DC motor.
name: y-axis
node_id: 2
motor:
  R: 0.45 ohm
  L: 4.5 mH
  kE: 0.55 V*s/rad
  kM: 0.55 Nm/A
  J: 6.0e-3 kg*m^2
  kfr: 1.2e-3 N*m*s/rad
nominal:
  speed: 180 rad/s
  voltage: 110 V
step: 1 ms                # 0.15 L/R = 1.5 ms
accuracy:
  current: 0.01
  speed: 0.01
  position: 0.005
criterion:
  # Chosen by `dcdiag-daemon calibrate`: the least c_run of 500 serviceable runs (0.5724) less a
  # 10 % margin; 10 s runs, seed 0; the eq. 19 value at w*/w^ = 1.114. See docs/detection.md.
  gamma: 0.515
  omega_min: 9 rad/s
limits:
  current: 30 A
  voltage: 120 V
  speed: 220 rad/s
frames:
  dbc: dcdiag.dbc
  current: TPDO2.CurrentActual
  speed: TPDO1.VelocityActual
  position: TPDO1.PositionActual
  planned_speed: TPDO2.VelocityDemand
  voltage: TPDO2.VoltageActual
  sync: true
trajectory: cnc
