# %% [markdown]
# # hiercon_mj from a notebook
#
# The CLI's commands as Python functions (`hiercon_mj.api`, re-exported from `hiercon_mj`). Open this file
# in Jupyter (jupytext) or VS Code as a notebook, or run it as a script:
# `python experiments/notebook_example.py [OUT_DIR]` (headless; the tests run it on the ideal driver).

# %%
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless; drop this line in a live notebook
import matplotlib.pyplot as plt

import hiercon_mj as hc

HERE = Path(__file__).resolve().parent if "__file__" in globals() else Path("experiments").resolve()
OUT = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="hiercon-notebook-"))

# %% [markdown]
# ## The experiment and its plan (`hiercon plan`)

# %%
exp = hc.load_experiment(HERE / "thesis_ch7.toml", {"run.seed": 1})
plan = hc.plan(exp)
for name, rp in plan.robots.items():
    print(f"{name}: prefix {rp.prefix}, suffix {rp.suffix} (cost {plan.cost:g})")

# %% [markdown]
# ## One run (`hiercon run`): summary, contracts, sample tables, figures

# %%
run = hc.run(exp, driver="ideal", duration=12.0, out=OUT / "run", figures=False)
print(run.verdict, "| spec satisfied:", run.summary["spec_satisfied"])
print(run.contracts[["contract", "holds", "margin", "unit"]].to_string(index=False))

# %%
s = run.samples  # one row per robot per estimator tick; units in s.attrs["units"]
print(s[["t", "x_true", "y_true", "p1_margin", "p3_margin"]].describe().loc[["min", "max"]])
worst = s.loc[s["p1_margin"].idxmin()]
print(f"worst P1 margin {worst.p1_margin * 1e3:.2f} mm at t = {worst.t:.2f} s")

# %%
fig, ax = plt.subplots(figsize=(6, 2.5))
for robot, g in s.groupby("robot"):
    ax.plot(g["t"], 1e3 * g["p1_margin"], label=f"{robot}: P1")
    ax.plot(g["t"], 1e3 * g["p3_margin"], label=f"{robot}: P3", alpha=0.7)
ax.set_xlabel(f"t [{s.attrs['units']['t']}]")
ax.set_ylabel("margin [mm]")
ax.legend()
fig.tight_layout()
fig.savefig(OUT / "margins.png", dpi=100)
print("figure:", OUT / "margins.png")

# %% [markdown]
# ## x_m, and the log in Foxglove
#
# `run.mid` is the mid-level state per period with its P2 margin. `run.run_dir / "log.mcap"` opens in
# Foxglove: its 3-D panel shows the cells, the plan, the MPC horizon and the robots (`/foxglove/...` topics).

# %%
print(run.mid[["t", "px", "py", "vx", "vy", "p2_margin"]].head())
print("log:", run.run_dir / "log.mcap")

# %% [markdown]
# ## More (each as long as its CLI command; not run here)
#
# ```python
# hc.sweep(HERE / "sweep_goto_gains.toml", out=OUT / "sweep", workers=2).rows   # DataFrame of the sweep
# hc.tune(HERE / "tune_thesis_gains.toml", out=OUT / "tune").trials             # DataFrame of the trials
# hc.calibrate(run.run_dir, out=OUT / "calibration")    # robot -> CalibrationResult (a MuJoCo/lab run)
# hc.compare(run.run_dir, closed_loop=False)            # sim-to-real gap
# ```
