"""Floor benchmark: measured vs predicted floor-to-block isolation (dB) from simulated data, and its cost.

The reference facility with floor sensors and a 3000 t foundation (config/facilities/spacecraft_shaker_350t_floor.yaml)
is simulated at 200 Hz with the default ambient excitation and sensor noise (1 µg/√Hz) plus a vertical shaker:
  1. sine tests at a few frequencies: the measured ratio (Welch, ±0.3 Hz around the sine, mean over sensors) beside
     the model's prediction (block accelerance and foundation accelerance x transmitted force), per seed;
  2. a random test (5 kN/√Hz) and an ambient run through ModalPipeline windows: the window's band value over the
     measurable test band (5-80 Hz) against the requirement, and what the floor measurement adds per window.
Medians over seeds; all from one run.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from isolation_monitor.core.model.rigid_body import RigidBodyModel
from isolation_monitor.core.monitor.effectiveness import predicted_floor_ratio, predicted_isolation, shaker_point
from isolation_monitor.core.oma.isolation import measured_isolation
from isolation_monitor.core.oma.pipeline import ModalPipeline, PipelineConfig
from isolation_monitor.core.sim.excitation import Excitation, Shaker
from isolation_monitor.core.sim.simulate import simulate
from isolation_monitor.io.config import load_facility, share_dir

FLOOR_FILE = share_dir() / "config" / "facilities" / "spacecraft_shaker_350t_floor.yaml"
FS = 200.0


def sine_table(model: RigidBodyModel, freqs: list[float], seeds: int, amplitude_n: float) -> None:
    print(f"1. sine tests, {amplitude_n / 1e3:g} kN vertical at the shaker, ambient + 1 µg/√Hz noise, "
          f"{seeds} seed(s), 40 s each")
    print(f"  {'f (Hz)':>7} {'predicted (dB)':>15} {'measured (dB)':>14} {'error (dB)':>11} {'transmissibility':>17}")
    pred_t = predicted_isolation(model)
    for f0 in freqs:
        meas = []
        for seed in range(seeds):
            ex = Excitation(shaker=Shaker(kind="sine", frequency_hz=f0, amplitude_n=amplitude_n))
            rec = simulate(model, 40.0, FS, excitation=ex, seed=seed)
            n = round(30.0 * FS)
            m = measured_isolation(rec.data[-n:], rec.floor[-n:], FS, band_hz=(f0 - 0.3, f0 + 0.3), segment_s=10.0,
                                   average=True)
            meas.append(m.band_db)
        pred = float(predicted_floor_ratio(model, [f0])[0])
        med = statistics.median(meas)
        t_db = float(np.interp(f0, pred_t.frequency_hz, pred_t.transmissibility_db.max(axis=1)))
        print(f"  {f0:7g} {pred:15.1f} {med:14.1f} {med - pred:+11.2f} {t_db:14.1f} dB")


def model_band_db(model: RigidBodyModel, band: tuple[float, float]) -> float:
    """The model's band value for a flat (random) vertical force: floor power over block power, 5-80 Hz, without
    ambient excitation or sensor noise."""
    fac = model.facility
    f = np.linspace(band[0], band[1], 800)
    at = shaker_point(model)
    d = np.array([0.0, 0.0, 1.0])
    floor = np.sum(np.abs(fac.foundation.accelerance(f) * (model.force_transmissibility(f, at).response @ d)) ** 2)
    block = np.mean([np.sum(np.abs(model.accelerance(f, at, s.position).response @ d) ** 2) for s in fac.sensors])
    return float(10 * np.log10(floor / block))


def window_table(model: RigidBodyModel, seeds: int, window_s: float) -> None:
    req = model.facility.requirements.transmissibility_db
    print(f"\n2. {window_s:g} s pipeline windows (default ambient + noise), band value over the measurable test band, "
          f"requirement {req:g} dB")
    config = PipelineConfig(window_s=window_s, overlap=0.0)
    rows = {"random shaker 5 kN/√Hz": Shaker(kind="random", force_asd=5000.0), "ambient (shaker off)": Shaker()}
    for label, shaker in rows.items():
        vals, with_floor, without = [], [], []
        for seed in range(seeds):
            rec = simulate(model, window_s, FS, excitation=Excitation(shaker=shaker), seed=100 + seed)
            rows_all = np.hstack([rec.data, rec.floor])
            t0 = time.perf_counter()
            (w,) = ModalPipeline(model, FS, config).push(rec.t, rows_all)
            with_floor.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            ModalPipeline(model, FS, config).push(rec.t, rec.data)
            without.append(time.perf_counter() - t0)
            vals.append(w.isolation.band_db)
        band = w.isolation.band_hz
        verdict = "meets" if statistics.median(vals) <= req else "misses"
        graded = (f"{verdict} (model without noise: {model_band_db(model, band):.1f} dB)" if shaker.kind != "off"
                  else "not graded (ambient)")
        print(f"  {label:<24} {band[0]:g}-{band[1]:g} Hz: median {statistics.median(vals):6.1f} dB "
              f"(range {min(vals):.1f} to {max(vals):.1f}), {graded}; window {statistics.median(with_floor):.2f} s "
              f"with floor vs {statistics.median(without):.2f} s without")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="one seed, fewer frequencies, 300 s windows (< 60 s)")
    args = parser.parse_args()
    model = RigidBodyModel.from_facility(load_facility(FLOOR_FILE))
    fd = model.facility.foundation
    print(f"facility {model.facility.name} with floor sensors {', '.join(model.facility.floor_sensor_names)}; "
          f"foundation {fd.mass / 1e3:g} t, resonances {', '.join(f'{f:.1f}' for f in fd.natural_frequency_hz)} Hz")
    freqs = [5.0, 10.0, 20.0, 40.0] if args.quick else [5.0, 7.0, 10.0, 15.0, 20.0, 30.0, 40.0, 60.0, 80.0]
    sine_table(model, freqs, 1 if args.quick else 5, 1e5)
    window_table(model, 1 if args.quick else 5, 300.0 if args.quick else 600.0)


if __name__ == "__main__":
    main()
