"""The closed-loop experiment: the paper's decoupled two-loop control at 500 Hz, with noise injection.

Everything here is this generator's own choice:

* controller at 500 Hz, commands held (zero-order hold) between samples and applied at once:
  decoupling De of eq. (19) from the (ideally known) radii and the nominal J(r) of eq. (3), a PI
  on tension (kp = 0.05 V/N, ki = 15 V/(N s)) into t_i and a PI on speed (kp = 0.3 V s/m,
  ki = 3 V/m) into v_i, plus a feed-forward of the nominal model's trim commands at the current
  radii (so that the slow radius drift leaves no ramp-following error). The tension loop crosses
  over near 4 Hz, well below the 46 Hz resonance, so it stays stable with every effect at its
  largest. The integrators are warm-started at the commands that hold the set-point with the true
  effects (the transport has been running for a long time), then a 0.3 s warm-up is discarded;
* injected excitation d1, d2 at both plant inputs (added after De, logged in d1, d2 and contained
  in u1, u2): independent *uniform* white noise through a one-pole low-pass at 120 Hz, held at
  500 Hz, 0.0115 V rms each: the tension varies by about 6 % rms, +-17 % (3 sigma) of 0.28 N;
* tension sensor: true (or lagged, load-cell filtered, delayed) tension + uniform white noise of 1.5 mN rms + an AR(1) drift of
  0.5 mN rms (pole 0.995), then a 12-bit converter over 0..1 N;
* velocities: encoder angle quantised to 2048 counts/rev (random offset), differenced over one
  sample, so omega_k is the mean over the previous interval (half a sample, 1 ms, behind t_k);
  theta1, theta2 columns are the quantised angles;
* V = (r1 omega1 + r2 omega2)/2 from the measured omegas and the radii; the r1, r2 columns are the
  true radii (an ideal radius estimate), and the controller uses them;
* radii: a noise-injection run is centred at r1 = 13 mm, r2 = 19 mm (+-0.1 mm per run; r1 falls by
  about 1.3 mm over a 2 s run at 5 m/s, eq. 1); a steady run starts at r1 = 17.9 mm (area
  conservation with the 13/19 mm pack gives r2 = 14.5 mm) so that 4096 samples fit on the pack;
* operating point: 5 m/s and 0.28 N unless given (``speed``, ``tension``): the set-points, the
  feed-forward and the warm start follow it;
* logged row k: t_k, the command applied over [t_k, t_k+1), the measurements taken at t_k.
"""

from __future__ import annotations

import math

import numpy as np

from ._effects import T_SET, V_SET, DelayLine, Effects, FirstOrderLag, SecondOrderSensor
from ._plant import DT_FINE, LX, NX_IDLER, Q1, Q2, R1, R2, SB, TH1, TH2, W1, W2, WR, Plant, S, inertia

FS = 500.0
TS = 1.0 / FS
SUB = int(round(TS / DT_FINE))  # 10 fine steps per sample
KP_T, KI_T = 0.05, 15.0
KP_V, KI_V = 0.3, 3.0
D_RMS = 0.0115  # V, injected noise level per input
D_CUTOFF = 120.0  # Hz
SENSOR_WHITE = 1.5e-3  # N rms
SENSOR_DRIFT = 0.5e-3  # N rms
ADC_STEP = 1.0 / 4096  # N
COUNTS = 2048
WARMUP = 0.3  # s
R1_MID, R2_MID = 13e-3, 19e-3
R1_STEADY = 17.9e-3  # a steady run of 4096 samples at 5 m/s runs r1 from 17.9 mm down to ~13.8 mm

COLUMNS = ("t", "u1", "u2", "omega1", "omega2", "T", "d1", "d2",
           "theta1", "theta2", "V", "r1", "r2", "v_ref", "T_ref")


def radii_at_start(params, r1_at, t_before, speed=V_SET):
    """Radii ``t_before`` seconds before reel 1 has radius ``r1_at`` (area conservation, r2 from the
    13/19 mm pack total), running at ``speed`` (5 m/s): d(r1^2)/dt = -eps V / pi from eq. (1)."""
    total = R1_MID**2 + R2_MID**2
    shift = params["thickness"] * speed * t_before / math.pi
    r1 = np.sqrt(r1_at**2 + shift)
    r2 = np.sqrt(total - r1_at**2 - shift)
    return r1, r2


def injection(rng, n, n_runs, fs=None):
    """Uniform white noise through a one-pole low-pass, scaled to D_RMS: shape (n, 2, n_runs), at
    ``fs`` [Hz] (default `FS`)."""
    fs = FS if fs is None else fs
    w = rng.uniform(-1.0, 1.0, size=(n + 200, 2, n_runs))
    a = math.exp(-2 * math.pi * D_CUTOFF / fs)
    from scipy.signal import lfilter  # on first use: scipy.signal costs about a second to import

    y = lfilter([1.0 - a], [1.0, -a], w, axis=0)[200:]
    # rms of the filtered uniform noise: var(w) = 1/3, gain^2 = (1-a)^2/(1-a^2) = (1-a)/(1+a)
    rms = math.sqrt((1.0 / 3.0) * (1.0 - a) / (1.0 + a))
    return y * (D_RMS / rms)


def sensor_noise(rng, n, n_runs):
    white = rng.uniform(-1.0, 1.0, size=(n, n_runs)) * SENSOR_WHITE * math.sqrt(3.0)
    p = 0.995
    e = rng.uniform(-1.0, 1.0, size=(n + 2000, n_runs)) * math.sqrt(3.0) * SENSOR_DRIFT * math.sqrt(1 - p * p)
    from scipy.signal import lfilter  # (idem)

    drift = lfilter([1.0], [1.0, -p], e, axis=0)[2000:]
    return white + drift


def run_experiment(params: dict, effects: dict | None, rng: np.random.Generator, n_runs: int,
                   n_samples: int, inject: bool = True, r1_first=None, speed: float = V_SET,
                   tension: float = T_SET, v_set=None, T_set=None, v_start: float | None = None,
                   fs: float | None = None) -> dict[str, np.ndarray]:
    """Simulate ``n_runs`` closed-loop runs side by side; returns columns of shape (n_samples, n_runs).

    ``r1_first``: reel-1 radius at the first recorded sample (array or float); by default chosen so
    that the middle of the record is at r1 = 13 mm, r2 = 19 mm (with +-0.1 mm jitter per run).
    ``speed`` [m/s], ``tension`` [N]: the operating point, the controller's set-points (and the
    feed-forward's and the warm start's). ``v_set``, ``T_set`` (n_samples,) [m/s], [N]: set-point
    schedules of the logged samples instead (speed and tension steps; the warm-up holds the
    operating point); the feed-forward follows them, the air film stays referred to the operating point.
    ``v_start`` [m/s]: the speed of the warm-up and of the initial state instead of ``speed`` (0: a
    start-up from rest; the tension held at ``tension`` throughout the warm-up). ``fs`` [Hz]: the
    controller's and the logger's rate (default `FS`, 500 Hz), one whose sample is a whole number of
    the `DT_FINE` integration steps (1 kHz: 5 per sample); the PI gains are the same continuous ones.
    """
    fs = FS if fs is None else float(fs)
    ts = 1.0 / fs
    sub = int(round(ts / DT_FINE))
    if sub < 1 or abs(sub * DT_FINE - ts) > 1e-9 * ts:
        raise ValueError(f"fs = {fs:g} Hz: expected a rate whose sample is a whole number of the {DT_FINE:g} s "
                         f"integration step (e.g. 500 or 1000 Hz)")
    v_start = float(speed) if v_start is None else float(v_start)
    fx = Effects(effects, params, speed, tension)
    plant = Plant(params, fx)
    n_warm = int(round(WARMUP * fs))
    n_tot = n_warm + n_samples
    if r1_first is None:
        r1_mid = R1_MID + rng.uniform(-1e-4, 1e-4, size=n_runs)
        r1_0, r2_0 = radii_at_start(params, r1_mid, WARMUP + 0.5 * n_samples * ts, speed)
    else:  # the warm-up rewound at its own speed (none from rest)
        r1_0, r2_0 = radii_at_start(params, np.broadcast_to(np.asarray(r1_first, float), (n_runs,)), WARMUP, v_start)
    fx.ecc_phase = rng.uniform(0, 2 * math.pi, size=n_runs)

    # initial state: steady at the set-point with the true effects
    v_sched = np.full(n_samples, float(speed)) if v_set is None else np.asarray(v_set, float)
    T_sched = np.full(n_samples, float(tension)) if T_set is None else np.asarray(T_set, float)
    if v_sched.shape != (n_samples,) or T_sched.shape != (n_samples,):
        raise ValueError(f"v_set, T_set: expected {n_samples} set-points each, got {v_sched.shape}, {T_sched.shape}")
    # the set-points of every sample, the warm-up at the operating point
    v_all = np.concatenate([np.full(n_warm, v_start), v_sched])
    T_all = np.concatenate([np.full(n_warm, float(tension)), T_sched])
    x = np.zeros((plant.nx, n_runs))
    x[R1], x[R2] = r1_0, r2_0
    x[W1], x[W2] = v_start / r1_0, v_start / r2_0
    x[TH1] = rng.uniform(0, 2 * math.pi, size=n_runs)
    x[TH2] = rng.uniform(0, 2 * math.pi, size=n_runs)
    t_true = fx.true_tension(tension)  # the loop holds the sensor's reading at the set-point
    x[LX] = fx.air_span_steady(np.full(n_runs, v_start), np.full(n_runs, t_true)) if fx.air_dL > 0 else 0.0
    if plant.nx == NX_IDLER:  # two spans and the roller turning with the tape
        x[S] = t_true * plant.L_a / plant.EA
        x[SB] = t_true * (plant.L_b + x[LX]) / plant.EA
        x[WR] = v_start / plant.r_r
    else:
        x[S] = t_true * (plant.L + x[LX]) / plant.EA
    u1e, u2e, tq1, tq2 = plant.equilibrium_inputs(r1_0, r2_0, v_start, t_true)
    x[Q1], x[Q2] = tq1, tq2

    def decoupling_gain(r1, r2):
        return r2 * inertia(params, r1) / (r1 * inertia(params, r2))

    nominal = Plant(params, Effects(None, params, speed, tension))

    def feedforward(r1, r2, v=speed, T=tension):
        u1, u2, _, _ = nominal.equilibrium_inputs(r1, r2, v, T)
        return np.stack([u1, u2])

    g0 = decoupling_gain(r1_0, r2_0)
    ff0 = feedforward(r1_0, r2_0, v_start)
    xi_v = 0.5 * ((u2e - ff0[1]) + (u1e - ff0[0]) / g0)
    xi_t = 0.5 * ((u2e - ff0[1]) - (u1e - ff0[0]) / g0)

    d = injection(rng, n_tot, n_runs, fs) if inject else np.zeros((n_tot, 2, n_runs))
    noise_T = sensor_noise(rng, n_tot, n_runs)
    delay = DelayLine(fx.delay, DT_FINE, np.stack([u1e, u2e]))
    T0, _ = plant.tension(x)
    sensor = FirstOrderLag(fx.sensor_tau, DT_FINE, T0)
    chain = fx.measurement_chain  # load cell -> sensor lag -> measurement delay, at the fine step
    if chain:
        load_cell = SecondOrderSensor(fx.lc_f, fx.lc_zeta, DT_FINE, T0) if fx.lc_f > 0 else None
        late = DelayLine(fx.meas_delay, DT_FINE, T0)  # steady pre-history: the starting tension
        T_sensed = np.array(T0, dtype=float)
    q = 2 * math.pi / COUNTS
    enc_off = rng.uniform(0, q, size=(2, n_runs))
    th_prev = np.floor((np.stack([x[TH1], x[TH2]]) - np.stack([x[W1], x[W2]]) * ts + enc_off) / q) * q

    out = {c: np.empty((n_samples, n_runs)) for c in COLUMNS}
    for k in range(n_tot):
        # --- sample at t_k ---
        if chain:
            T_true = T_sensed
        elif fx.sensor_tau > 0:
            T_true = sensor.y
        else:
            T_true, _ = plant.tension(x)
        T_m = np.round((fx.reading(T_true) + noise_T[k]) / ADC_STEP) * ADC_STEP
        th_q = np.floor((np.stack([x[TH1], x[TH2]]) + enc_off) / q) * q
        w_m = (th_q - th_prev) / ts
        th_prev = th_q
        r1, r2 = x[R1].copy(), x[R2].copy()
        V_m = 0.5 * (r1 * w_m[0] + r2 * w_m[1])
        # --- controller ---
        e_t = T_all[k] - T_m
        e_v = v_all[k] - V_m
        t_i = KP_T * e_t + xi_t
        v_i = KP_V * e_v + xi_v
        xi_t = xi_t + KI_T * ts * e_t
        xi_v = xi_v + KI_V * ts * e_v
        g = decoupling_gain(r1, r2)
        u = np.stack([g * (v_i - t_i), v_i + t_i]) + feedforward(r1, r2, v_all[k], T_all[k]) + d[k]
        if k >= n_warm:
            j = k - n_warm
            o = out
            o["t"][j] = j * ts
            o["u1"][j], o["u2"][j] = u
            o["omega1"][j], o["omega2"][j] = w_m
            o["T"][j] = T_m
            o["d1"][j], o["d2"][j] = d[k]
            o["theta1"][j], o["theta2"][j] = th_q
            o["V"][j] = V_m
            o["r1"][j], o["r2"][j] = r1, r2
            o["v_ref"][j] = v_all[k]
            o["T_ref"][j] = T_all[k]
        # --- plant over one sample interval ---
        for _ in range(sub):
            ud = delay.push_read(u)
            x = plant.heun(x, ud)
            if chain:
                T_fine = plant.tension(x)[0]
                if load_cell is not None:
                    T_fine = load_cell.step(T_fine)
                if fx.sensor_tau > 0:
                    T_fine = sensor.step(T_fine)
                T_sensed = late.push_read(T_fine)
            elif fx.sensor_tau > 0:
                sensor.step(plant.tension(x)[0])
    return out
