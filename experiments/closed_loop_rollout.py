"""Can ``mujoco.rollout`` batch the closed loop? Per 10 ms tick, step K independent arenas.

Each of K simulations (e.g. K sweep points of ``team3``) needs, every 10 ms tick, its controller in Python
between steps. The only batching left is *across* simulations: per tick, one ``rollout`` call steps all
K arenas ``nstep = 10`` on a thread pool (physics in parallel, the GIL released) from their current states,
then each controller reads its arena's new state. Baseline: K ``mj_step(m, d, nstep=10)`` calls, one
after another, as K closed loops in one process would do. Both paths step the same states with the same
constant controls; the rollout path copies each arena's last state back (``mj_setState``) and runs
``mj_forward`` so the driver's pose sampling could read it (what a closed loop on rollout needs), and is
also timed without that read-back (the stepping alone).

Run: ``PYTHONPATH=. python experiments/closed_loop_rollout.py [K ...]`` (prints one line per K).
"""

from __future__ import annotations

import statistics
import sys
import time

import mujoco
import numpy as np
from mujoco import rollout

from hiercon_mj.experiment import load_experiment
from hiercon_mj.resources import scenario_path
from hiercon_mj.runtime.setup import build_components, make_driver, start_poses

TICKS, NSTEP = 200, 10  # 2 s of 10 ms ticks at the 1 ms physics step


def main(ks: list[int]) -> None:
    exp = load_experiment(scenario_path("team3"))
    comps = build_components(exp)
    drivers = [make_driver(exp, comps.workspace, "mujoco") for _ in range(max(ks))]
    for d in drivers:
        d.reset(poses=start_poses(exp), seed=0)
    m = drivers[0].model
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(m, spec)
    ctrl = 0.5 * (m.actuator_ctrlrange[:, 0] + m.actuator_ctrlrange[:, 1]) if m.nu else np.zeros(0)
    print(f"team3 arena: nq {m.nq}, nu {m.nu}, nstate {nstate}; {TICKS} ticks of {NSTEP} steps")
    with rollout.Rollout(nthread=2) as ro:
        for k in ks:
            datas = [drivers[i].data for i in range(k)]
            thread_data = [mujoco.MjData(m) for _ in range(2)]
            serial, batched, bare = [], [], []
            for _ in range(3):  # interleaved repetitions
                for d in datas:
                    d.ctrl[:] = ctrl
                t0 = time.perf_counter()
                for _ in range(TICKS):
                    for d in datas:
                        mujoco.mj_step(m, d, nstep=NSTEP)
                serial.append(time.perf_counter() - t0)
                state = np.empty((k, nstate))
                for i, d in enumerate(datas):
                    mujoco.mj_getState(m, d, state[i], spec)
                control = np.tile(ctrl, (k, NSTEP, 1))
                out = np.empty((k, NSTEP, nstate))
                sens = np.empty((k, NSTEP, m.nsensordata))
                t0 = time.perf_counter()
                for _ in range(TICKS):
                    ro.rollout([m] * k, thread_data, state, control, nstep=NSTEP, state=out, sensordata=sens,
                               skip_checks=True)
                    state = out[:, -1, :].copy()
                    for i, d in enumerate(datas):  # what the controllers would read back
                        mujoco.mj_setState(m, d, state[i], spec)
                        mujoco.mj_forward(m, d)
                batched.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                for _ in range(TICKS):  # the stepping alone, no read-back (a lower bound of the batched path)
                    ro.rollout([m] * k, thread_data, state, control, nstep=NSTEP, state=out, sensordata=sens,
                               skip_checks=True)
                    state = out[:, -1, :].copy()
                bare.append(time.perf_counter() - t0)
            s, b, r = statistics.median(serial), statistics.median(batched), statistics.median(bare)
            print(f"K={k:2d}: serial mj_step {1e6 * s / TICKS / k:6.1f} us per arena-tick; rollout + read-back "
                  f"{1e6 * b / TICKS / k:6.1f} us (serial/rollout {s / b:.2f}); rollout alone "
                  f"{1e6 * r / TICKS / k:6.1f} us ({s / r:.2f})")
    for d in drivers:
        d.close()


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [1, 2, 4, 8])
