"""The compiled chain of the time-domain fit (`tapeid.ident._fit_logs`): one RK4 sample of a model
with the forward sensitivities of its state and outputs, chained over the samples of each window,
compiled to C once per model structure and cached on disk (`SensitivityStep`, `chain_key`)."""

from __future__ import annotations

import ctypes
import functools
import hashlib
import inspect
import os
from pathlib import Path

import casadi as ca
import numpy as np

from tapeid.errors import SolverError
from tapeid.model import Simulator, TransportModel, compiled_library, effects_key, file_digest, generated_source, openmp_flags


class SensitivityStep:
    """One RK4 sample of a model with the forward sensitivities of its state and outputs to
    ``n_dir`` directions, chained over the samples of each window (module doc).

    The sensitivities go through the sample's Jacobians: ``S_next = d x_next / d [x, p, frac, g]
    [S; dP; dfrac; dg]`` (CasADi picks forward or reverse mode for each Jacobian, and the measured
    tension's is one row, by reverse mode), exact as ``jtimes`` along the directions but about a
    third of its operations (``jtimes`` carries every direction through every parameter of the
    sample). With a C compiler the step and a driver that chains it over the samples and the
    windows (one thread per window, OpenMP) are one library, compiled once per model structure and
    cached on disk under a key of what it depends on (`chain_key`), so that a cached library
    loads without building the expression graph; without one, the step is mapped over the windows
    and chained over the samples in CasADi's virtual machine (``mapaccum``).
    """

    def __init__(self, model, sample_time: float, substeps: int, n_dir: int):
        self.model, self.sample_time, self.substeps, self.n_dir = model, sample_time, substeps, n_dir
        self.nx, self.n_p = model.n_states, len(model.parameter_names)
        key = chain_key(model, sample_time, substeps, n_dir)
        tag = repr((model.state_names, model.parameter_names, sample_time, substeps, n_dir))
        self.name = f"tapeid_logs_step_{hashlib.sha1(tag.encode()).hexdigest()[:10]}"
        self._functions: tuple[ca.Function, ca.Function] | None = None
        flags = CHAIN_FLAGS + openmp_flags()
        library = compiled_library(self.name, self._source, flags, key)
        self.chain = None
        if library is not None:
            self.chain = ctypes.CDLL(str(library)).tapeid_logs_chain
            self.chain.restype = ctypes.c_int
            self.chain.argtypes = [ctypes.c_longlong] * 4 + [ctypes.c_void_p] * 16
        self.maps: dict[int, ca.Function] = {}

    @classmethod
    def of(cls, model, sample_time: float, substeps: int, n_dir: int) -> SensitivityStep:
        key = (chain_key(model, sample_time, substeps, n_dir) or id(model), model.state_names,
               model.parameter_names, sample_time, substeps, n_dir)
        if key not in _STEPS:
            _STEPS[key] = cls(model, sample_time, substeps, n_dir)
        return _STEPS[key]

    def functions(self) -> tuple[ca.Function, ca.Function]:
        """The sample with its sensitivities ``(x, S, u_prev, u, p, dP, frac, dfrac, g, dg) ->
        (x_next, S_next, y, dy, T_g, dT_g)``, and without ``(x, u_prev, u, p, frac, g) -> (x_next,
        y, T_g)`` (a trial step's cost)."""
        if self._functions is None:
            sim = Simulator(self.model, self.sample_time, self.substeps, compile=False)
            nx, n_p, n_dir = self.nx, self.n_p, self.n_dir
            x, S = ca.SX.sym("x", nx), ca.SX.sym("S", nx, n_dir)
            up, un = ca.SX.sym("u_prev", 2), ca.SX.sym("u", 2)
            p, dP = ca.SX.sym("p", n_p), ca.SX.sym("dP", n_p, n_dir)
            fr, dfr = ca.SX.sym("frac"), ca.SX.sym("dfrac", 1, n_dir)
            g, dg = ca.SX.sym("g"), ca.SX.sym("dg", 1, n_dir)
            x_next, y = sim.sample(x, up, un, p, fr)
            # the tension at the fraction g of the sample (the measurement delay's building block)
            T_g = sim.measure(x, up, un, p, fr, g) if sim.measure is not None else y[1]
            arg, seed = ca.vertcat(x, p, fr, g), ca.vertcat(S, dP, dfr, dg)
            sens = [ca.densify(ca.jacobian(out, arg) @ seed) for out in (x_next, y, T_g)]
            step = ca.Function(f"{self.name}_sens", [x, S, up, un, p, dP, fr, dfr, g, dg],
                               [x_next, sens[0], y, sens[1], T_g, sens[2]], {"cse": True})
            plain = ca.Function(f"{self.name}_plain", [x, up, un, p, fr, g], [x_next, y, T_g], {"cse": True})
            self._functions = (step, plain)
        return self._functions

    def _source(self) -> str:
        """The C library: CasADi's two functions and the driver that chains them (`CHAIN_DRIVER`)."""
        step, plain = self.functions()
        return generated_source(step, plain, name=self.name) + CHAIN_DRIVER.replace(
            "STEP", step.name()).replace("PLAIN", plain.name()).replace("NX", str(self.nx)).replace(
            "ND", str(self.n_dir))

    def run(self, x0: np.ndarray, S0: np.ndarray, u_prev: np.ndarray, u_now: np.ndarray, p: np.ndarray,
            dP: np.ndarray, frac: float, dfrac: np.ndarray, g: float, dg: np.ndarray, sensitivities: bool = True):
        """The windows replayed: x0 (R, nx), S0 (R, nx, n_dir), inputs (R, W, 2), p (n_p,), dP (n_p,
        n_dir), dfrac and dg (n_dir,) -> X (R, W, nx) the states after each sample, Y (R, W, 2) the
        outputs at each sample, T_g (R, W), and with ``sensitivities`` their derivatives along the
        directions S (R, W, nx, n_dir), dY (R, W, 2, n_dir), dT_g (R, W, n_dir) (else None)."""
        R, W, _ = u_now.shape
        nx, nd = self.nx, self.n_dir
        if self.chain is None:
            return self._run_vm(x0, S0, u_prev, u_now, p, dP, frac, dfrac, g, dg, sensitivities)
        c = np.ascontiguousarray
        args = [c(x0, float), c(S0.transpose(0, 2, 1), float), c(u_prev, float), c(u_now, float), c(p, float),
                c(dP.T, float), np.array([frac], float), c(dfrac, float), np.array([g], float), c(dg, float)]
        X, Y, T = np.empty((R, W, nx)), np.empty((R, W, 2)), np.empty((R, W))
        S, dY, dT = (np.empty((R, W, nd, nx)), np.empty((R, W, nd, 2)), np.empty((R, W, nd))) if sensitivities \
            else (np.empty(1), np.empty(1), np.empty(1))
        outs = [X, S, Y, dY, T, dT]
        threads = max(1, min(R, chain_threads()))
        failed = self.chain(int(sensitivities), threads, R, W, *(a.ctypes.data for a in args + outs))
        if failed:
            raise SolverError(f"the replay of the logged inputs failed in {failed} windows", "diverged")
        if not sensitivities:
            return X, Y, T, None, None, None
        return X, Y, T, S.transpose(0, 1, 3, 2), dY.transpose(0, 1, 3, 2), dT

    def _run_vm(self, x0, S0, u_prev, u_now, p, dP, frac, dfrac, g, dg, sensitivities):
        """`run` in CasADi's virtual machine (no C compiler): the step mapped over the windows and
        chained over the samples, the windows side by side in each sample's block of columns."""
        R, W, _ = u_now.shape
        nx, nd = self.nx, self.n_dir
        key = (R, W)
        if key not in self.maps:
            step = self.functions()[0]
            self.maps[key] = step.map(R, "serial").mapaccum(f"{step.name()}_record", W, [0, 1], [0, 1])
        col = lambda a: a.transpose(2, 1, 0).reshape(a.shape[2], W * R)  # noqa: E731 (R, W, m) -> (m, k*R + r)
        out = self.maps[key](x0.T, S0.transpose(1, 0, 2).reshape(nx, R * nd), col(u_prev), col(u_now),
                             np.tile(p[:, None], (1, R * W)), np.tile(dP, (1, R * W)), np.full((1, R * W), frac),
                             np.tile(dfrac[None, :], (1, R * W)), np.full((1, R * W), g),
                             np.tile(dg[None, :], (1, R * W)))
        xn, sn, y, dy, tg, dtg = (np.asarray(o) for o in out)
        X = xn.reshape(nx, W, R).transpose(2, 1, 0)
        Y = y.reshape(2, W, R).transpose(2, 1, 0)
        T = tg.reshape(W, R).T
        if not sensitivities:
            return X, Y, T, None, None, None
        return (X, Y, T, sn.reshape(nx, W, R, nd).transpose(2, 1, 0, 3), dy.reshape(2, W, R, nd).transpose(2, 1, 0, 3),
                dtg.reshape(W, R, nd).transpose(1, 0, 2))


_STEPS: dict[tuple, SensitivityStep] = {}

#: Compiler flags of the chain: -O1 compiles the ~55,000 statements of one sample with its
#: sensitivities in about 7 s, in parts (`tapeid.model._codegen.split_functions`; 22 s as one
#: function), once per model structure, cached on disk; -O2 takes twice as long and runs no
#: faster, -O0 compiles in 2 s and runs 4-5x slower.
CHAIN_FLAGS = ("-O1",)

#: The driver of the compiled chain: each window (one per thread) from its initial state and
#: sensitivity, sample after sample, each sample's state the next one's start (CasADi's column-
#: major layout: a sensitivity block is n_dir columns of nx). ``sens`` 0 replays without them.
CHAIN_DRIVER = r"""
#include <stdlib.h>
CASADI_SYMBOL_EXPORT int tapeid_logs_chain(casadi_int sens, casadi_int n_threads, casadi_int R, casadi_int W,
    const casadi_real* x0, const casadi_real* S0, const casadi_real* u_prev, const casadi_real* u,
    const casadi_real* p, const casadi_real* dP, const casadi_real* frac, const casadi_real* dfrac,
    const casadi_real* g, const casadi_real* dg, casadi_real* X, casadi_real* S, casadi_real* Y,
    casadi_real* dY, casadi_real* T, casadi_real* dT) {
  const casadi_int nx = NX, nd = ND;
  casadi_int r, failed = 0;
  #pragma omp parallel for schedule(dynamic, 1) num_threads(n_threads) reduction(+:failed)
  for (r = 0; r < R; ++r) {
    casadi_int sz_arg, sz_res, sz_iw, sz_w, k;
    const casadi_real** arg;
    casadi_real** res;
    casadi_int* iw;
    casadi_real* w;
    if (sens) STEP_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    else PLAIN_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    arg = malloc((sz_arg + 1) * sizeof(casadi_real*));
    res = malloc((sz_res + 1) * sizeof(casadi_real*));
    iw = malloc((sz_iw + 1) * sizeof(casadi_int));
    w = malloc((sz_w + 1) * sizeof(casadi_real));
    if (arg && res && iw && w) {
      for (k = 0; k < W; ++k) {
        casadi_int i = r * W + k;
        arg[0] = k ? X + (i - 1) * nx : x0 + r * nx;
        if (sens) {
          arg[1] = k ? S + (i - 1) * nx * nd : S0 + r * nx * nd;
          arg[2] = u_prev + 2 * i; arg[3] = u + 2 * i; arg[4] = p; arg[5] = dP; arg[6] = frac; arg[7] = dfrac;
          arg[8] = g; arg[9] = dg;
          res[0] = X + i * nx; res[1] = S + i * nx * nd; res[2] = Y + 2 * i; res[3] = dY + 2 * i * nd;
          res[4] = T + i; res[5] = dT + i * nd;
          if (STEP(arg, res, iw, w, 0)) { failed += 1; break; }
        } else {
          arg[1] = u_prev + 2 * i; arg[2] = u + 2 * i; arg[3] = p; arg[4] = frac; arg[5] = g;
          res[0] = X + i * nx; res[1] = Y + 2 * i; res[2] = T + i;
          if (PLAIN(arg, res, iw, w, 0)) { failed += 1; break; }
        }
      }
    } else {
      failed += 1;
    }
    free(arg); free(res); free(iw); free(w);
  }
  return (int) failed;
}
"""


def chain_threads() -> int:
    """Threads of the compiled chain (one window each): ``OMP_NUM_THREADS`` when it is set, else one
    per core. A worker process of the report's batch or of the test suite runs with one
    (`tapeid.workers`): there is a process per core already, and a chain's second thread would only
    wait for a core (its windows' results are the same with any number of threads)."""
    try:
        return max(1, int(os.environ.get("OMP_NUM_THREADS", "")))
    except ValueError:
        return os.cpu_count() or 1


def chain_key(model, sample_time: float, substeps: int, n_dir: int) -> str | None:
    """What the compiled chain of ``model`` depends on (`SensitivityStep`): its states, parameters
    and effects (class and options), the sampling, the number of directions, CasADi's version and
    the source of the model package, of `SensitivityStep` and its driver and of each effect's
    module. None when an effect's source is no file or its options have no stable text (the
    generated source is then hashed instead)."""
    effects = effects_key(model)
    if effects is None:
        return None
    parts = [repr((model.state_names, model.parameter_names, float(sample_time), int(substeps), int(n_dir),
                   ca.__version__)), _code_digest(), *effects]
    return "\n".join(parts)


@functools.lru_cache(maxsize=1)
def _code_digest() -> str:
    """The hash of the code every chain is built from: the model package and `SensitivityStep`."""
    sources = [file_digest(str(f)) or "" for f in sorted(Path(inspect.getfile(TransportModel)).parent.glob("*.py"))]
    return hashlib.sha256("\n".join([*sources, inspect.getsource(SensitivityStep), CHAIN_DRIVER]).encode()).hexdigest()


