"""The exported controller as C: the header of its numbers and the step a drive runs (issue 26, item 3).

`c_header(doc)` renders an `export_design` document as ``controller.h``: the numbers as
``static const float`` data (C89), the state struct ``tapeid_state``, the input struct
``tapeid_input`` and the prototypes of ``tapeid_init`` and ``tapeid_step``. `c_source(doc)` is
``controller.c``, single-precision C99 with no allocation and no library beyond ``<math.h>``:

- the encoder velocities (count difference over one sample, section II-A);
- the radii: measured, or eq. (34) from the radii noted before the run and the ratio of the
  encoder speeds, updated under Appendix C's condition and smoothed; r2 from eq. (32);
- the tape speed V of eq. (10);
- the gain schedule of section III-B (stopped / start-up / steady) with its first-order ramp;
- both loops' second-order sections in transposed direct form II;
- the decoupling of eq. (19) with J(r) of eq. (3), and the friction bias of eq. (30).

It is the run-time controller of `tapeid.control.ControllerRuntime` with ARC and the monitor off,
as `tapeid.control.ReferenceController` (``reference.py``) is in numpy; tests/test_export.py runs
both on logged runs and compares every command sample. Two choices keep float from changing a
decision the double-precision runtime takes: the schedule's timer is a sample count
(``TAPEID_SETTLE_SAMPLES``, the number of sample periods the runtime's double-precision timer
adds up before it reaches the settling time), and the encoder counts stay integers (``long``).

`c_replay()` is ``replay.c``: a host program (stdio) that feeds a logged run's measured inputs,
one sample a line, through ``tapeid_step`` and prints the commands, to check the C on a real log
before it goes on a drive.
"""

from __future__ import annotations

__all__ = [
    "c_header",
    "c_replay",
    "c_source",
    "settle_samples",
]

import math
from collections.abc import Mapping
from typing import Any

#: |1 + a1 + a2| below this marks a section's pole at z = 1 (the integrator), as
#: `tapeid.control.DiscreteLoop.steady_state` decides it.
INTEGRATOR_TOL = 1e-9
#: Upper bound on the settling time in samples (the timer count saturates there).
MAX_SETTLE_SAMPLES = 10_000_000


def _cident(name: str) -> str:
    out = "".join(c if c.isalnum() else "_" for c in name).upper()
    return out if not out[:1].isdigit() else "_" + out


def _f(x: float) -> str:
    """A C float literal (always with a point or exponent before the ``f`` suffix)."""
    text = f"{float(x):.9g}"
    if not any(c in text for c in ".eE"):
        text += ".0"
    return text + "f"


def settle_samples(settle_time_s: float, sample_time_s: float) -> int:
    """Samples after a change of v_ref until the runtime's timer reaches ``settle_time_s``.

    The runtime adds the sample time to a double-precision timer each sample and calls the phase
    settled once the timer is at least the settling time; this counts those additions the same
    way, so that the C's integer count switches the schedule at the very sample the runtime does.
    """
    t, n = 0.0, 0
    while t < settle_time_s and n < MAX_SETTLE_SAMPLES:
        t += sample_time_s
        n += 1
    return n


def _loop_hold(sos: list[list[float]]) -> tuple[int, list[float]]:
    """(index of the integrator section or -1, the DC gain of each section with 0 at the integrator)."""
    k_int, dc = -1, []
    for i, (b0, b1, b2, _, a1, a2) in enumerate(sos):
        den = 1.0 + a1 + a2
        if abs(den) < INTEGRATOR_TOL:
            k_int = i if k_int < 0 else k_int
            dc.append(0.0)
        else:
            dc.append((b0 + b1 + b2) / den)
    return k_int, dc


def c_header(doc: Mapping[str, Any]) -> str:
    """``controller.h``: the document's numbers (``static const``), the state and input structs, the prototypes (C89)."""
    guard = f"TAPEID_CONTROLLER_{_cident(doc['design'])}_H"
    dt = float(doc["sample_time_s"])
    counts = int(doc["encoder"]["counts_per_rev"])
    lines = [f"/* {doc['format']}: controller '{doc['design']}' exported by tapeid {doc['tapeid_version']}.",
             " * Second-order sections {b0, b1, b2, 1, a1, a2}, transposed direct form II:",
             " *   y = b0 x + s1; s1 = b1 x - a1 y + s2; s2 = b2 x - a2 y;",
             " * the loop gain multiplies the scaled error at the cascade input.",
             " * controller.c implements tapeid_init and tapeid_step on these numbers. */",
             f"#ifndef {guard}", f"#define {guard}", "",
             f'#define TAPEID_VERSION "{doc["tapeid_version"]}"',
             f'#define TAPEID_CONTROLLER_FORMAT "{doc["format"]}"',
             f"static const float TAPEID_SAMPLE_RATE_HZ = {_f(doc['sample_rate_hz'])};",
             f"static const float TAPEID_SAMPLE_TIME_S = {_f(dt)};",
             f"static const float TAPEID_TENSION_SENSOR_GAIN = {_f(doc['tension_sensor_gain_v_per_n'])};",
             f"static const int TAPEID_ENCODER_COUNTS_PER_REV = {counts};",
             "/* [rad/s] per count of difference over one sample (section II-A) */",
             f"static const float TAPEID_ENCODER_RAD_S_PER_COUNT = {_f(2 * math.pi / (counts * dt))};", ""]
    for name, loop in doc["loops"].items():
        n = len(loop["sections"])
        up = _cident(name)
        sos = [s["sos"] for s in loop["sections"]]
        k_int, dc = _loop_hold(sos)
        lines.append(f"#define TAPEID_{up}_N_SECTIONS {n}")
        lines.append(f"static const float TAPEID_{up}_GAIN = {_f(loop['gain'])};")
        rows = ",\n".join("    {" + ", ".join(_f(c) for c in s["sos"]) + "}  /* " + s["name"] + " */"
                          for s in loop["sections"])
        lines += [f"static const float TAPEID_{up}_SOS[{n}][6] = {{", rows, "};",
                  "/* the section holding the integrator (-1: none) and each section's DC gain (0 there),",
                  " * for tapeid_init's start at a held command */",
                  f"#define TAPEID_{up}_INTEGRATOR {k_int}",
                  f"static const float TAPEID_{up}_DC_GAIN[{n}] = {{{', '.join(_f(x) for x in dc)}}};", ""]
    dc = doc["decoupling"]
    tab = dc["radius_table"]
    m = len(tab["r_m"])
    lines += ["/* eq. (3): J(r) = J_m + K_J (r^4 - r_inner^4) */",
              f"static const float TAPEID_J_M = {_f(dc['J_m'])};", f"static const float TAPEID_K_J = {_f(dc['K_J'])};",
              f"static const float TAPEID_R_INNER = {_f(dc['r_inner'])};", f"#define TAPEID_RADIUS_TABLE_N {m}",
              f"static const float TAPEID_RADIUS_TABLE_R[{m}] = {{{', '.join(_f(x) for x in tab['r_m'])}}};",
              f"static const float TAPEID_RADIUS_TABLE_J[{m}] = {{{', '.join(_f(x) for x in tab['J_kg_m2'])}}};"]
    pk = dc["pack_table"]
    n = len(pk["a"])
    lines += [f"#define TAPEID_PACK_TABLE_N {n}  /* decoupling a along {pk['note']} */"]
    for key, name in (("r1_m", "R1"), ("r2_m", "R2"), ("a", "A")):
        lines.append(f"static const float TAPEID_PACK_TABLE_{name}[{n}] = {{{', '.join(_f(x) for x in pk[key])}}};")
    lines.append("")
    for table in ("schedule", "radius", "friction_bias"):
        for key, val in doc[table].items():
            if isinstance(val, bool):
                lines.append(f"static const int TAPEID_{_cident(table)}_{_cident(key)} = {int(val)};")
            elif isinstance(val, (int, float)):
                lines.append(f"static const float TAPEID_{_cident(table)}_{_cident(key)} = {_f(val)};")
            elif table == "radius" and key == "source":
                lines.append(f"static const int TAPEID_RADIUS_MEASURED = {int(val == 'measured')};")
    s, rd = doc["schedule"], doc["radius"]
    tau_r = float(rd["filter_time_s"])
    lines += ["/* the schedule's timer as a count: samples from a change of v_ref to the settled phase */",
              f"#define TAPEID_SETTLE_SAMPLES {settle_samples(float(s['settle_time_s']), dt)}L",
              "/* first-order steps per sample: the gain factors' ramp, the radius estimate's smoothing */",
              f"static const float TAPEID_GAIN_RAMP_ALPHA = {_f(dt / (float(s['gain_ramp_s']) + dt))};",
              f"static const float TAPEID_RADIUS_ALPHA = {_f(dt / (tau_r + dt) if tau_r > 0 else 1.0)};", ""]
    lines += _C_DECLARATIONS.splitlines()
    lines += ["", f"#endif /* {guard} */", ""]
    return "\n".join(lines)


_C_DECLARATIONS = """\
/* The controller's state; tapeid_init sets it, tapeid_step advances it one sample. */
typedef struct {
    float tension[2 * TAPEID_TENSION_N_SECTIONS];   /* (s1, s2) of each tension-loop section */
    float velocity[2 * TAPEID_VELOCITY_N_SECTIONS]; /* (s1, s2) of each velocity-loop section */
    long count1_prev, count2_prev; /* encoder counts of the previous sample */
    float area;                    /* r1_0^2 + r2_0^2 [m^2], eq. (32) */
    float r1_hat, r2_hat;          /* the radii [m] of the decoupling and of V */
    float v_ref_prev;              /* the previous speed reference [m/s] */
    long settle_count;             /* samples since v_ref changed, held at TAPEID_SETTLE_SAMPLES */
    float g_v, g_t;                /* the schedule's gain factors, ramped (section III-B) */
    float gain_scale_v, gain_scale_t; /* extra factors on the loop gains (1: the design) */
    float omega1, omega2, V;       /* the last sample's encoder speeds [rad/s] and tape speed [m/s] */
} tapeid_state;

/* One sample's inputs. */
typedef struct {
    long count1, count2;  /* encoder counts, TAPEID_ENCODER_COUNTS_PER_REV per revolution */
    float T_meas;         /* measured tension [N] */
    float r1, r2;         /* measured radii [m], read only when TAPEID_RADIUS_MEASURED */
    float v_ref, T_ref;   /* speed [m/s] and tension [N] references */
    float d1, d2;         /* added to the commands [V] (an injection; 0 in normal running) */
} tapeid_input;

/* Start at radii r1_0, r2_0 [m] (noted before the run, eq. (34)) holding the commands u1_0, u2_0 [V]
 * at zero error without a bump: the integrators carry De^-1 (u_0 - v_bias) (eqs. (19), (30)).
 * omega1_0, omega2_0 [rad/s] select the friction bias; count1_prev, count2_prev are the encoder
 * counts one sample before the first step; the schedule starts in the phase of v_ref [m/s] and
 * settled (0/1). Returns 0, or -1 when a loop without an integrator would have to hold a nonzero
 * output (its states are then zero). */
int tapeid_init(tapeid_state *s, float r1_0, float r2_0, float gain_scale_v, float gain_scale_t,
                float u1_0, float u2_0, float omega1_0, float omega2_0, long count1_prev, long count2_prev,
                float v_ref, int settled);

/* One sample: the commands u[0], u[1] [V] to the two reel amplifiers. */
void tapeid_step(tapeid_state *s, const tapeid_input *in, float u[2]);"""


_C_SOURCE = """\
/* {format}: controller '{design}' exported by tapeid {version}.
 * The run-time controller of section III (ARC and the run-time monitor not included):
 * encoder speeds, radii (eq. (34)), tape speed (eq. (10)), gain schedule (section III-B),
 * both loops' sections, decoupling (eq. (19)) and friction bias (eq. (30)).
 * Single precision, C99, no allocation, no library beyond <math.h>. */
#include <math.h>

#include "controller.h"

static float sgn(float x)
{{
    return (float)((x > 0.0f) - (x < 0.0f));
}}

/* eq. (3): the reel's inertia at radius r [m] */
static float inertia(float r)
{{
    float r2 = r * r, ri2 = TAPEID_R_INNER * TAPEID_R_INNER;
    return TAPEID_J_M + TAPEID_K_J * (r2 * r2 - ri2 * ri2);
}}

/* eq. (30): static friction bias below the speed threshold, Coulomb bias above it */
static float friction_bias(float u_c, float omega)
{{
    if (!TAPEID_FRICTION_BIAS_ENABLED)
        return 0.0f;
    return fabsf(omega) < TAPEID_FRICTION_BIAS_THRESHOLD_RAD_S ? TAPEID_FRICTION_BIAS_STATIC_V * sgn(u_c)
                                                                : TAPEID_FRICTION_BIAS_COULOMB_V * sgn(omega);
}}

/* the cascade of n sections on input x (transposed direct form II) */
static float cascade(float *st, const float sos[][6], int n, float x)
{{
    int i;
    for (i = 0; i < n; ++i) {{
        const float *c = sos[i];
        float y = c[0] * x + st[2 * i];
        st[2 * i] = c[1] * x - c[4] * y + st[2 * i + 1];
        st[2 * i + 1] = c[2] * x - c[5] * y;
        x = y;
    }}
    return x;
}}

/* states that hold the cascade's output at `output` with zero input: the integrator section k
 * carries it, the sections after it pass it at their DC gain */
static int hold(float *st, const float sos[][6], const float *dc, int n, int k, float output)
{{
    int i;
    float after = 1.0f, x = 0.0f;
    if (k < 0) {{
        for (i = 0; i < 2 * n; ++i)
            st[i] = 0.0f;
        return output == 0.0f ? 0 : -1;
    }}
    for (i = k + 1; i < n; ++i)
        after *= dc[i];
    for (i = 0; i < n; ++i) {{
        float y = i < k ? 0.0f : i == k ? output / after : x * dc[i];
        st[2 * i + 1] = sos[i][2] * x - sos[i][5] * y;
        st[2 * i] = y - sos[i][0] * x;
        x = y;
    }}
    return 0;
}}

/* section III-B: the gain factors' targets in the phase given by v_ref and the timer */
static void schedule_targets(const tapeid_state *s, float v_ref, int settled, float *g_v, float *g_t)
{{
    int stopped = fabsf(v_ref) <= TAPEID_SCHEDULE_STOPPED_SPEED_M_S;
    *g_v = (settled && !stopped ? TAPEID_SCHEDULE_VELOCITY_STEADY_GAIN : TAPEID_SCHEDULE_VELOCITY_STARTUP_GAIN)
           * s->gain_scale_v;
    *g_t = (stopped ? TAPEID_SCHEDULE_TENSION_STOPPED_GAIN
                    : settled ? TAPEID_SCHEDULE_TENSION_STEADY_GAIN : TAPEID_SCHEDULE_TENSION_STARTUP_GAIN)
           * s->gain_scale_t;
}}

int tapeid_init(tapeid_state *s, float r1_0, float r2_0, float gain_scale_v, float gain_scale_t,
                float u1_0, float u2_0, float omega1_0, float omega2_0, long count1_prev, long count2_prev,
                float v_ref, int settled)
{{
    /* eq. (19): u = De [v_i, t_i] + v_bias with De = [[a, -a], [1, 1]], a = r2 J(r1) / (r1 J(r2)) */
    float a = r2_0 * inertia(r1_0) / (r1_0 * inertia(r2_0));
    float w1 = (u1_0 - friction_bias(u1_0, omega1_0)) / a;  /* v_i - t_i */
    float w2 = u2_0 - friction_bias(u2_0, omega2_0);        /* v_i + t_i */
    int ok_t, ok_v;
    ok_t = hold(s->tension, TAPEID_TENSION_SOS, TAPEID_TENSION_DC_GAIN, TAPEID_TENSION_N_SECTIONS,
                TAPEID_TENSION_INTEGRATOR, 0.5f * (w2 - w1));
    ok_v = hold(s->velocity, TAPEID_VELOCITY_SOS, TAPEID_VELOCITY_DC_GAIN, TAPEID_VELOCITY_N_SECTIONS,
                TAPEID_VELOCITY_INTEGRATOR, 0.5f * (w1 + w2));
    s->count1_prev = count1_prev;
    s->count2_prev = count2_prev;
    s->area = r1_0 * r1_0 + r2_0 * r2_0;
    s->r1_hat = r1_0;
    s->r2_hat = r2_0;
    s->v_ref_prev = v_ref;
    s->settle_count = settled ? TAPEID_SETTLE_SAMPLES : 0L;
    s->gain_scale_v = gain_scale_v;
    s->gain_scale_t = gain_scale_t;
    schedule_targets(s, v_ref, settled, &s->g_v, &s->g_t);
    s->omega1 = omega1_0;
    s->omega2 = omega2_0;
    s->V = 0.5f * (r1_0 * omega1_0 + r2_0 * omega2_0);
    return ok_t == 0 && ok_v == 0 ? 0 : -1;
}}

void tapeid_step(tapeid_state *s, const tapeid_input *in, float u[2])
{{
    float w1, w2, r1, r2, V, g_v_target, g_t_target, e_t, e_v, t_i, v_i, a;
    int update, changed, settled;

    /* encoder differencing over one sample (section II-A): counts stay integers */
    w1 = (float)(in->count1 - s->count1_prev) * TAPEID_ENCODER_RAD_S_PER_COUNT;
    w2 = (float)(in->count2 - s->count2_prev) * TAPEID_ENCODER_RAD_S_PER_COUNT;

    /* radii: eq. (34) from r1_0, r2_0 and the speed ratio (eq. (33)), updated only when the tape is
     * taut and both reels turn the same way (Appendix C), smoothed; r2 from eq. (32) */
    update = in->T_meas > TAPEID_RADIUS_MIN_TENSION_N && w1 * w2 > 0.0f
             && fabsf(w1) > TAPEID_RADIUS_MIN_SPEED_RAD_S && fabsf(w2) > TAPEID_RADIUS_MIN_SPEED_RAD_S;
    if (update) {{
        float ratio = w1 / (fabsf(w2) > 1e-9f ? w2 : 1e-9f);
        float r1_34 = sqrtf(s->area / (ratio * ratio + 1.0f));  /* eq. (34) */
        r1 = s->r1_hat + TAPEID_RADIUS_ALPHA * (r1_34 - s->r1_hat);
    }} else {{
        r1 = s->r1_hat;
    }}
    r2 = sqrtf(fmaxf(s->area - r1 * r1, 1e-12f));  /* eq. (32) */
    if (TAPEID_RADIUS_MEASURED) {{
        r1 = in->r1;
        r2 = in->r2;
    }}

    V = 0.5f * (r1 * w1 + r2 * w2);  /* eq. (10) */

    /* gain schedule (section III-B), bumpless through the first-order ramp of the factors */
    changed = fabsf(in->v_ref - s->v_ref_prev) > 1e-9f;
    if (changed)
        s->settle_count = 0L;
    else if (s->settle_count < TAPEID_SETTLE_SAMPLES)
        s->settle_count += 1L;
    settled = s->settle_count >= TAPEID_SETTLE_SAMPLES;
    schedule_targets(s, in->v_ref, settled, &g_v_target, &g_t_target);
    s->g_v += TAPEID_GAIN_RAMP_ALPHA * (g_v_target - s->g_v);
    s->g_t += TAPEID_GAIN_RAMP_ALPHA * (g_t_target - s->g_t);

    /* loop compensators: the error scaled by the schedule (and, for tension, the sensor gain [V/N]) */
    e_t = s->g_t * TAPEID_TENSION_SENSOR_GAIN * (in->T_ref - in->T_meas);
    e_v = s->g_v * (in->v_ref - V);
    t_i = cascade(s->tension, TAPEID_TENSION_SOS, TAPEID_TENSION_N_SECTIONS, TAPEID_TENSION_GAIN * e_t);
    v_i = cascade(s->velocity, TAPEID_VELOCITY_SOS, TAPEID_VELOCITY_N_SECTIONS, TAPEID_VELOCITY_GAIN * e_v);

    /* decoupling, eq. (19), with the controller's radii, then the friction bias, eq. (30) */
    a = r2 * inertia(r1) / (r1 * inertia(r2));
    u[0] = a * (v_i - t_i);
    u[1] = v_i + t_i;
    u[0] += friction_bias(u[0], w1) + in->d1;
    u[1] += friction_bias(u[1], w2) + in->d2;

    s->count1_prev = in->count1;
    s->count2_prev = in->count2;
    s->r1_hat = r1;
    s->r2_hat = r2;
    s->v_ref_prev = in->v_ref;
    s->omega1 = w1;
    s->omega2 = w2;
    s->V = V;
}}
"""


_C_REPLAY = """\
/* Replay a logged run through the exported controller (a host program, not for the drive).
 * stdin, first line:  r1_0 r2_0 gain_scale_v gain_scale_t u1_0 u2_0 omega1_0 omega2_0 count1_prev
 *                     count2_prev v_ref settled
 * then one sample a line: count1 count2 T_meas r1 r2 v_ref T_ref d1 d2
 * stdout: u1 u2 [V] per sample.
 * Build: cc -std=c99 -O2 controller.c replay.c -lm -o replay */
#include <stdio.h>

#include "controller.h"

int main(void)
{
    double r1_0, r2_0, gv, gt, u1, u2, w1, w2, v_ref, T, r1, r2, vr, Tr, d1, d2;
    long c1p, c2p, c1, c2;
    int settled;
    tapeid_state s;
    if (scanf("%lf %lf %lf %lf %lf %lf %lf %lf %ld %ld %lf %d", &r1_0, &r2_0, &gv, &gt, &u1, &u2, &w1, &w2,
              &c1p, &c2p, &v_ref, &settled) != 12) {
        fprintf(stderr, "replay: the first line must hold the 12 numbers of tapeid_init\\n");
        return 2;
    }
    if (tapeid_init(&s, (float)r1_0, (float)r2_0, (float)gv, (float)gt, (float)u1, (float)u2, (float)w1,
                    (float)w2, c1p, c2p, (float)v_ref, settled) != 0) {
        fprintf(stderr, "replay: a loop without an integrator cannot hold the initial command\\n");
        return 2;
    }
    while (scanf("%ld %ld %lf %lf %lf %lf %lf %lf %lf", &c1, &c2, &T, &r1, &r2, &vr, &Tr, &d1, &d2) == 9) {
        tapeid_input in;
        float u[2];
        in.count1 = c1;
        in.count2 = c2;
        in.T_meas = (float)T;
        in.r1 = (float)r1;
        in.r2 = (float)r2;
        in.v_ref = (float)vr;
        in.T_ref = (float)Tr;
        in.d1 = (float)d1;
        in.d2 = (float)d2;
        tapeid_step(&s, &in, u);
        printf("%.9g %.9g\\n", (double)u[0], (double)u[1]);
    }
    return 0;
}
"""


def c_source(doc: Mapping[str, Any]) -> str:
    """``controller.c``: ``tapeid_init`` and ``tapeid_step`` on ``controller.h``'s numbers (C99, float)."""
    return _C_SOURCE.format(format=doc["format"], design=doc["design"], version=doc["tapeid_version"])


def c_replay() -> str:
    """``replay.c``: a host program that runs a log's measured inputs through ``tapeid_step`` (stdio)."""
    return _C_REPLAY
