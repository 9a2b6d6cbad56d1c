# Reference facility: the 350 t spacecraft vibration-test system of the seed paper (Table 1), reconstructed
# from its text. Facility frame: x along the block (9 m), y across, z up; origin on the block's bottom face
# at its centre. SI units: m, kg, kg·m², N/m, N·s/m. The model works about the combined CG wherever the origin is.
#
# Fixed by the paper:
#   - T-section reinforced-concrete block, 9 m long, 4 m high: web 2.5 x 2.5 m (below), flange 1.5 m high and
#     4.5 m wide (on top); block mass 293 t. (Concrete density implied: 293 t / 117 m³ = 2504 kg/m³, so the
#     masses of web and flange below are in proportion to their volumes.)
#   - 350 t in all, shaker centred on the block, slip table on the -x side.
#   - 20 spring systems in 10 lines of 2, 2470 N/mm horizontal and 1350 N/mm vertical each; dampers at the four
#     corner systems; the block is carried under the flanges; the CG lies near the spring level.
# Assumed here (not given by the paper), chosen within plausible ranges so that the model lands within 3 % of the
# paper's "Math Mod." column:
#   - springs act at the underside of the flange (z = 2.5 m), near the middle of its 1 m overhang
#     (y = +-1.72 m; the overhang spans |y| = 1.25 ... 2.25 m);
#   - the 10 lines are evenly spaced over 7.95 m (x = -3.975 ... 3.975 m);
#   - payload of 57 t: shaker 40 t with its CG 1.0 m above the block top, a 9 t base plate on the top (inertia
#     of a 3 x 3 x 0.3 m slab; only its mass and inertia matter, not its density), an 8 t slip table
#     (2 x 2 x 0.5 m) centred 3.5 m on the -x side, 0.05 m above the block top;
#   - shaker inertia about its own centre 2.2e4 / 2.2e4 / 2.7e4 kg·m² (a compact 2 m class body);
#   - corner dampers of 30 kN·s/m along each axis, giving 1.5-4.2 % modal damping (the paper gives no value);
#   - the 5 t of spring-system mass is neglected, as the paper does;
#   - four triaxial accelerometers on the block top near its corners.
name: spacecraft-shaker-350t
description: Spacecraft vibration-test facility, 350 t T-section block on 20 spring systems (seed paper, Table 1)
bodies:
  - {name: block_web, mass: 140865, center: [0, 0, 1.25], box: [9.0, 2.5, 2.5]}
  - {name: block_flange, mass: 152135, center: [0, 0, 3.25], box: [9.0, 4.5, 1.5]}
  - {name: shaker, mass: 40000, center: [0, 0, 5.0], inertia: [[2.2e4, 0, 0], [0, 2.2e4, 0], [0, 0, 2.7e4]]}
  - {name: base_plate, mass: 9000, center: [0, 0, 4.15], box: [3.0, 3.0, 0.3]}
  - {name: slip_table, mass: 8000, center: [-3.5, 0, 4.3], box: [2.0, 2.0, 0.5]}
supports:
  - {name: S01, position: [-3.9750, -1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [3.0e4, 3.0e4, 3.0e4]}  # corner system with viscous damper
  - {name: S02, position: [-3.9750, 1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [3.0e4, 3.0e4, 3.0e4]}  # corner system with viscous damper
  - {name: S03, position: [-3.0917, -1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S04, position: [-3.0917, 1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S05, position: [-2.2083, -1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S06, position: [-2.2083, 1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S07, position: [-1.3250, -1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S08, position: [-1.3250, 1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S09, position: [-0.4417, -1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S10, position: [-0.4417, 1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S11, position: [0.4417, -1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S12, position: [0.4417, 1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S13, position: [1.3250, -1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S14, position: [1.3250, 1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S15, position: [2.2083, -1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S16, position: [2.2083, 1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S17, position: [3.0917, -1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S18, position: [3.0917, 1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [0, 0, 0]}
  - {name: S19, position: [3.9750, -1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [3.0e4, 3.0e4, 3.0e4]}  # corner system with viscous damper
  - {name: S20, position: [3.9750, 1.72, 2.5], stiffness: [2.47e6, 2.47e6, 1.35e6], damping: [3.0e4, 3.0e4, 3.0e4]}  # corner system with viscous damper
sensors:
  - {name: A1, topic: isolation_block/a1/imu, position: [4.4, 2.2, 4.0]}
  - {name: A2, topic: isolation_block/a2/imu, position: [-4.4, 2.2, 4.0]}
  - {name: A3, topic: isolation_block/a3/imu, position: [-4.4, -2.2, 4.0]}
  - {name: A4, topic: isolation_block/a4/imu, position: [4.4, -2.2, 4.0]}
requirements:
  max_frequency_hz: 3.0        # rigid-body modes must stay below 3 Hz (sine sweeps start at 5 Hz)
  transmissibility_db: -20.0   # isolation better than -20 dB at 1 m from the test system
  test_band_hz: [5.0, 2000.0]
