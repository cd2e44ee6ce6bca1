# %% [markdown]
# # fusion from Python: smooth the bundled PX4 flight, plot it, compare estimators
#
# The script twin of `docs/api_example.ipynb` (same cells). Run from the project root:
# `python docs/api_example.py` (figures go to `out/api_example/`).

# %%
import os
import warnings
from pathlib import Path

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import fusion

warnings.simplefilter("ignore")             # the set-up's notes on what the log lacks
ROOT = Path(os.environ.get("FUSION_ROOT", "."))
LOG = ROOT / "data" / "px4_fixedwing" / "InputFilesPX4_flow.zip"
OUT = Path(os.environ.get("FUSION_OUT", ROOT / "out" / "api_example"))
OUT.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# Four estimators on the same log, each a `Trajectory` (SI units, radians) with its sigmas
# where the estimator gives them.

# %%
runs = {
    "batch smoother": fusion.smooth(LOG, grade="consumer"),
    "EKF + RTS": fusion.filter(LOG, grade="consumer"),
    "EKF forward": fusion.filter(LOG, grade="consumer", rts=False),
    "fixed lag 10 s": fusion.online(LOG, grade="consumer", lag=10.0),
}
for name, tr in runs.items():
    print(f"{name:15s} {len(tr.t)} epochs, {tr.t[-1] - tr.t[0]:.1f} s, std: {tr.pos_std is not None}")

# %%
df = runs["EKF + RTS"].to_dataframe()
print(df[["t_gps_sow[s]", "lat[deg]", "lon[deg]", "h[m]", "yaw[deg]", "pos_std_N[m]"]].describe().T)

# %% [markdown]
# Residuals against the GNSS fixes: the independent measurement (the onboard PX4 estimate is
# another estimator, not truth). The estimators saw these fixes; to score on fixes they never
# saw, withhold GNSS in outages (`fusion validate`).

# %%
from fusion.io._logutil import ned_offset  # noqa: E402

gnss = runs["batch smoother"].meta["gnss"]


def residuals(tr):
    """North/east distance [m] of the track from each fix inside its time span."""
    k = (gnss.t >= tr.t[0]) & (gnss.t <= tr.t[-1])
    lat = np.interp(gnss.t[k], tr.t, tr.lat)
    lon = np.interp(gnss.t[k], tr.t, tr.lon)
    h = np.interp(gnss.t[k], tr.t, tr.h)
    d = ned_offset(gnss.lat[k], gnss.lon[k], gnss.h[k], lat, lon, h)
    return gnss.t[k], np.hypot(d[:, 0], d[:, 1])


table = {}
for name, tr in runs.items():
    t, r = residuals(tr)
    table[name] = (float(np.sqrt(np.mean(r ** 2))), float(np.max(r)))
    print(f"{name:15s} horizontal residual to the fixes: RMS {table[name][0]:.2f} m, max {table[name][1]:.2f} m")

# %%
fig, ax = plt.subplots(1, 2, figsize=(13, 5), constrained_layout=True)
lat0, lon0 = gnss.lat[0], gnss.lon[0]
for name, tr in runs.items():
    d = ned_offset(lat0, lon0, 0.0, tr.lat, tr.lon, tr.h)
    ax[0].plot(d[:, 1], d[:, 0], lw=1, label=name)
g = ned_offset(lat0, lon0, 0.0, gnss.lat, gnss.lon, gnss.h)
ax[0].plot(g[:, 1], g[:, 0], "k.", ms=2, label="GNSS fixes")
ax[0].set(xlabel="east [m]", ylabel="north [m]", title="track", aspect="equal")
ax[0].legend(fontsize=8)
ekf = runs["EKF + RTS"]
t0 = ekf.t[0]
ax[1].plot(ekf.t - t0, 3 * ekf.pos_std[:, 0], "C1", label="EKF + RTS 3 sigma north")
ax[1].plot(ekf.t - t0, 3 * ekf.pos_std[:, 2], "C1--", label="EKF + RTS 3 sigma down")
for name, tr in runs.items():
    t, r = residuals(tr)
    ax[1].plot(t - t0, r, ".", ms=2, label=f"{name} residual")
ax[1].set(xlabel="time [s]", ylabel="[m]", yscale="log", title="horizontal residual to the fixes")
ax[1].legend(fontsize=7)
fig.savefig(OUT / "api_example.png", dpi=100)
print("figure ->", OUT / "api_example.png")

# %%
fusion.export(runs["batch smoother"], "kml", OUT / "px4_fixedwing.kml", rate=5)
print("Google Earth track ->", OUT / "px4_fixedwing.kml")
