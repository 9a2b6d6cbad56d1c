# The seed paper's Table 1, "Test" column, as a measured modal table for `isolation-monitor calibrate`.
# The paper gives frequencies only (no damping, no shapes) and does not say how they were measured.
# mode: the paper pairs each test value with its math-model mode in the same row, and our reconstruction
#   of the facility orders its modes as the paper's math model does (docs/facility.md), so row n is design mode n.
# frequency_std_hz (assumed): values are printed to 0.01 Hz; 0.01 Hz (0.5-0.8 %) is taken as the 1-σ of a
#   test value, rounding and measurement together. Mode 3 is printed as the range "1.36-140" (1.36-1.40 Hz):
#   its middle, 1.38 Hz, with 1-σ 0.02 Hz.
# Modes 5 and 6 are both printed 1.97 Hz (one peak counted twice?): see docs/facility.md.
facility: spacecraft-shaker-350t
source: seed paper Table 1, test column
modes:
  - {mode: 1, label: Pitching, frequency_hz: 1.27, frequency_std_hz: 0.01}
  - {mode: 2, label: Rolling, frequency_hz: 1.32, frequency_std_hz: 0.01}
  - {mode: 3, label: Rocking, frequency_hz: 1.38, frequency_std_hz: 0.02}
  - {mode: 4, label: Rocking, frequency_hz: 1.84, frequency_std_hz: 0.01}
  - {mode: 5, label: Rocking, frequency_hz: 1.97, frequency_std_hz: 0.01}
  - {mode: 6, label: Pit. & Roll., frequency_hz: 1.97, frequency_std_hz: 0.01}
