# Z axis carrying a heavy ram: a large 1.1 N*m/A DC motor.
name: z-axis
node_id: 3
motor:
  R: 0.12 ohm
  L: 2.4 mH
  kE: 1.1 V*s/rad
  kM: 1.1 Nm/A
  J: 0.06 kg*m^2
  kfr: 0.015 N*m*s/rad
nominal:
  speed: 200 rad/s
  voltage: 240 V
step: 1 ms                # 0.15 L/R = 3 ms
accuracy:
  current: 0.01
  speed: 0.01
  position: 0.005
criterion:
  # Chosen by `dcdiag-daemon calibrate`: the least c_run of 500 serviceable runs (0.757) less a 10
  # % margin; 10 s runs, seed 0; the eq. 19 value at w*/w^ = 1.075. See docs/detection.md.
  gamma: 0.681
  omega_min: 10 rad/s
limits:
  current: 60 A
  voltage: 260 V
  speed: 240 rad/s
frames:
  dbc: dcdiag.dbc
  current: TPDO2.CurrentActual
  speed: TPDO1.VelocityActual
  position: TPDO1.PositionActual
  planned_speed: TPDO2.VelocityDemand
  voltage: TPDO2.VoltageActual
  sync: true
trajectory: cnc
