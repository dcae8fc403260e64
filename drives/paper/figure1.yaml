# The drive of the paper's Figure 1 (SimInTech model): nominal speed 160 rad/s, T = 1 ms.
# The paper's own step is above 0.15 L/R, so `check` notes Euler's loss of accuracy.
name: paper-figure1
node_id: 9
motor:
  R: 1.2 ohm
  L: 5 mH
  kE: 0.6 V*s/rad
  kM: 0.6 Nm/A
  J: 0.01 kg*m^2
  kfr: 0.002 N*m*s/rad
nominal:
  speed: 160 rad/s
  voltage: 110 V
step: 1 ms
accuracy:
  current: 0.01
  speed: 0.01
  position: 0.01
criterion:
  gamma: 0.05
  omega_min: 8 rad/s
limits:
  current: 20 A
  voltage: 120 V
  speed: 330 rad/s
