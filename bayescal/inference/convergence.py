"""Convergence across independent emcee ensembles: E ensembles, then split R-hat and bulk / tail ESS across them.

Why several ensembles. The walkers of one affine-invariant ensemble are not independent chains (each move
of a walker uses the positions of the others), so R-hat and ESS computed with walkers as chains only hint at
convergence. :func:`bayescal.inference.sampling.sample_ensembles` runs ``ensembles`` (``[fit] ensembles``, default 4) ensembles one after
the other, each exactly as :func:`bayescal.inference.sampling.sample_posterior` runs one (own seed, own initial walkers
drawn from the prior and resampled by likelihood, blocks until the chain is ``autocorr_multiple`` tau long or
``max_steps``), and judges convergence by comparing the ensembles, which are independent Markov chains.

Seeds: ensemble 0 uses the fit's ``seed`` itself (so ``ensembles = 1`` reproduces the former single-ensemble
fit bit for bit); ensemble k >= 1 uses ``SeedSequence([seed, k])`` (a 32-bit hash of the pair, so the
ensembles of one fit never share a stream and neither do those of fits with different seeds). Same seed, same
numbers.

Kept draws. Each ensemble drops its own burn-in (2 tau_max of that ensemble); all are thinned by the same
step, the smallest of the ensembles' tau_min / 2; each then keeps its last n draws, n the smallest count over
the ensembles (a longer ensemble loses a little more of its start), so the posterior stays a rectangular
ArviZ (chain, draw) array.

Layout of the posterior file (:data:`CHAIN_LAYOUT`): one ArviZ chain per ensemble, its draws the kept steps in
order with the walkers of a step one after the other (draw = kept step x walkers + walker). That is the very
array the R-hat below is computed on, so ``arviz.rhat(idata)`` and the r_hat of ``arviz.summary(idata)`` on
the file are the fit's (with one ensemble arviz, which needs two chains, gives NaN; the fit's R-hat then
compares the ensemble's time halves, below). ``sample_stats.walker`` and ``sample_stats.step`` give each draw's walker and emcee
step; ``acceptance_fraction`` is over (chain, walker). Files written before (chains = ensemble x walkers,
``sample_stats.chain_ensemble`` naming the ensemble of each chain) still load (:func:`draws_by_ensemble`).
arviz's own ESS on this layout is NOT the fit's: the walker-interleaved series has the sawtooth
autocorrelation described below, and arviz's ESS of it overstates; the fit's ESS is in
``sample_stats.ess_bulk`` / ``ess_tail`` and in :func:`bayescal.inference.netcdf.summary_table`.

The diagnostic (:func:`cross_ensemble_diagnostics`), per parameter, on the kept draws x[e, t, w] (ensemble,
kept step, walker):

* R-hat: ``arviz.rhat(method="rank")``, the rank-normalised split R-hat of Vehtari et al. (2021, Bayesian
  Analysis 16, 667; the larger of the bulk and the folded-tail value), with each ensemble as ONE chain: its
  draws of all walkers in step order (t-major). Split R-hat only uses the means and variances of the chain
  halves, so the order of the walkers within a step does not matter, and the split at the midpoint is a split
  in time. Between-half variance of the ensemble means against the within-half variance of all draws: its
  scale is the posterior's, as for ordinary chains (R-hat - 1 ~ 1 / (2 x ESS of a half)), and ensembles stuck
  in different places give R-hat >> 1. With one ensemble there is nothing to compare across: R-hat is then over
  the two time halves of that ensemble (arviz splits them again), a stationarity check only.
* ESS: not ``arviz.ess`` on those flattened chains: the walker-interleaved series has a sawtooth
  autocorrelation (near zero at lags below the walker count, positive at multiples of it), which breaks Geyer's
  truncation and overstates ESS; nor on walkers as chains, which ignores the correlation between walkers. The
  ensemble is a Markov chain on the positions of all walkers, and the walker mean m_g[e, t] = mean_w g(x[e, t,
  w]) of a function g is a scalar function of its state, so ``arviz.ess(method="mean")`` of m_g over the E
  ensembles (split chains, Geyer's initial monotone sequence) is sound. The estimate of E[g] by the mean of all
  draws equals the mean of m_g, so its variance is var+(m_g) / ESS(m_g), and the ESS of g over all draws is
  var(g) ESS(m_g) / var+(m_g) (var+ the split-chain variance estimate arviz uses; the walkers of a stationary
  ensemble are independent at one step, so the ratio is about the walker count, and the correlation across
  walkers and steps is all in ESS(m_g)). Bulk ESS: g = the rank-normalised draw (pooled ranks, z-scores, as
  ``arviz.ess(method="bulk")``); tail ESS: the smaller of those of the indicators g = 1{x <= q05} and
  1{x <= q95} (pooled quantiles, as ``method="tail"``). Capped at N log10 N (N all kept draws), as arviz caps.
  With one walker per ensemble these are arviz's own bulk and tail ESS.

Verdict: converged only when, for every parameter, R-hat < :data:`RHAT_MAX` (1.01) and bulk and tail ESS
>= :data:`ESS_MIN` (400), the thresholds Vehtari et al. (2021) recommend; a NaN fails. The fit's overall
``converged`` also needs every ensemble to have reached its autocorrelation target.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

RHAT_MAX = 1.01  # split R-hat across ensembles must be below this, per parameter
ESS_MIN = 400  # bulk and tail ESS over all kept draws must be at least this, per parameter
TAIL_PROBS = (0.05, 0.95)  # quantiles of the tail ESS (as arviz)
CHAIN_LAYOUT = "ensemble"  # posterior attribute chain_layout of files with one chain per ensemble (module doc)

METHOD = ("split R-hat: arviz.rhat(method='rank') with each ensemble's kept draws (all walkers, step order) as "
          "one chain; ESS bulk / tail: arviz.ess(method='mean') of the per-step walker mean of the rank-normalised "
          "draws / of the 5 % and 95 % quantile indicators over the ensembles, times var(g) / var+(walker mean) "
          "(bayescal.inference.convergence)")


def _az():
    """arviz, without its FutureWarnings (the classic InferenceData API this package uses)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import arviz as az
    return az


def verdict_text() -> str:
    return f"split R-hat < {RHAT_MAX:g} and bulk and tail ESS >= {ESS_MIN:g} per parameter"


# ---- the diagnostic ------------------------------------------------------------------------------
def _split(m: np.ndarray) -> np.ndarray:
    """(E, T) -> (2E, T // 2), the middle draw dropped when T is odd (as arviz splits)."""
    half = m.shape[1] // 2
    return np.concatenate([m[:, :half], m[:, m.shape[1] - half:]], axis=0)


def _var_plus(m: np.ndarray) -> float:
    """arviz's split-chain estimate of the marginal variance of a chain array (E, T)."""
    s = _split(m)
    n = s.shape[1]
    if n < 2:
        return float("nan")
    within = float(np.mean(np.var(s, axis=1, ddof=1)))
    between = float(np.var(np.mean(s, axis=1), ddof=1)) if s.shape[0] > 1 else 0.0
    return (n - 1) / n * within + between


def _z_scale(x: np.ndarray) -> np.ndarray:
    """Rank-normalised values (pooled average ranks, Blom offset 3/8), as arviz's bulk ESS / R-hat."""
    from scipy.stats import norm, rankdata

    r = rankdata(x.ravel(), method="average").reshape(x.shape)
    return norm.ppf((r - 0.375) / (x.size + 0.25))


def _ess_of_mean(g: np.ndarray) -> float:
    """ESS over all draws of the mean of g, g (E, T, W) one function of each draw (see the module text)."""
    m = g.mean(axis=2)
    vp = _var_plus(m)
    s2 = float(np.var(g, ddof=1))
    if not (np.isfinite(vp) and vp > 0 and s2 > 0) or m.shape[1] < 4:
        return float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ess_m = float(_az().ess(m, method="mean"))
    n = g.size
    return min(s2 * ess_m / vp, n * math.log10(n))


def _ess_bulk(x: np.ndarray) -> float:
    return _ess_of_mean(_z_scale(x))


def _ess_tail(x: np.ndarray) -> float:
    out = []
    for p in TAIL_PROBS:
        q = np.quantile(x, p)
        out.append(_ess_of_mean((x <= q).astype(float)))
    return float(min(out)) if all(np.isfinite(out)) else float("nan")


def _rhat(x: np.ndarray) -> float:
    """Rank-normalised split R-hat with each ensemble (E, T, W) flattened in step order as one chain."""
    E, T, W = x.shape
    chains = x.reshape(E, T * W)
    if E == 1:  # nothing to compare across: the two time halves of the one ensemble (arviz needs two chains)
        half = T // 2
        chains = np.stack([x[0, :half].ravel(), x[0, T - half:].ravel()])
    if chains.shape[1] < 4:
        return float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(_az().rhat(chains, method="rank"))


@dataclass
class ConvergenceDiagnostics:
    """Cross-ensemble R-hat and ESS per parameter, the per-ensemble ESS and means, and the verdict."""

    names: list[str]
    rhat: np.ndarray  # (d,)
    ess_bulk: np.ndarray  # (d,)
    ess_tail: np.ndarray  # (d,)
    ensemble_mean: np.ndarray  # (E, d)
    ensemble_ess_bulk: np.ndarray  # (E, d), within each ensemble alone
    ensembles: int
    draws: int  # all kept draws per parameter (E x T x W)

    @property
    def ok_per_parameter(self) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            return (np.nan_to_num(self.rhat, nan=np.inf) < RHAT_MAX) & (np.nan_to_num(self.ess_bulk) >= ESS_MIN) \
                & (np.nan_to_num(self.ess_tail) >= ESS_MIN)

    @property
    def ok(self) -> bool:
        return bool(np.all(self.ok_per_parameter))

    def table(self) -> str:
        """The per-parameter table with the thresholds and the verdict (for the fit's output)."""
        w = max(9, *(len(n) for n in self.names))
        across = (f"across {self.ensembles} ensembles" if self.ensembles > 1 else
                  "1 ensemble: R-hat over its time halves only, nothing to compare across")
        lines = [f"convergence ({across}; {self.draws} kept draws per parameter; needs {verdict_text()}): "
                 f"{'converged' if self.ok else 'NOT converged'}",
                 f"  {'parameter':<{w}}  {'R-hat':>7}  {'ESS bulk':>9}  {'ESS tail':>9}  ok"]
        for j, n in enumerate(self.names):
            lines.append(f"  {n:<{w}}  {self.rhat[j]:7.4f}  {self.ess_bulk[j]:9.0f}  {self.ess_tail[j]:9.0f}  "
                         f"{'yes' if self.ok_per_parameter[j] else 'NO'}")
        return "\n".join(lines)


def cross_ensemble_diagnostics(draws: np.ndarray, names: list[str] | None = None) -> ConvergenceDiagnostics:
    """R-hat / ESS across ensembles of ``draws`` (E, T, W, d): ensembles, kept steps in order, walkers,
    parameters; (E, T, d) is read as one walker per ensemble (ordinary chains)."""
    x = np.asarray(draws, dtype=float)
    if x.ndim == 3:
        x = x[:, :, None, :]
    if x.ndim != 4:
        raise ValueError(f"draws must be (ensembles, steps, walkers, parameters), got shape {x.shape}")
    E, T, W, d = x.shape
    names = list(names) if names is not None else [f"x{j}" for j in range(d)]
    rhat, eb, et = np.empty(d), np.empty(d), np.empty(d)
    e_ess = np.empty((E, d))
    for j in range(d):
        xj = x[..., j]
        rhat[j] = _rhat(xj)
        eb[j] = _ess_bulk(xj)
        et[j] = _ess_tail(xj)
        for e in range(E):
            e_ess[e, j] = _ess_bulk(xj[e:e + 1])
    return ConvergenceDiagnostics(names=names, rhat=rhat, ess_bulk=eb, ess_tail=et,
                                  ensemble_mean=x.mean(axis=(1, 2)), ensemble_ess_bulk=e_ess, ensembles=E,
                                  draws=int(E * T * W))


# ---- several ensembles ---------------------------------------------------------------------------
def ensemble_seed(seed: int, k: int) -> int:
    """The seed of ensemble k of a fit with ``seed``: the seed itself for k = 0, a hash of (seed, k) after."""
    if k == 0:
        return int(seed)
    return int(np.random.SeedSequence([int(seed), int(k)]).generate_state(1, np.uint32)[0])


@dataclass
class EnsembleResult:
    """E :class:`bayescal.inference.sampling.PosteriorResult` ensembles combined; what ``to_inference_data`` reads
    (``samples``, ``lp_samples``, ``acceptance_fraction``, ``tau``, ``converged``, ...) over all of them."""

    names: list[str]
    ensembles: list[Any]  # PosteriorResult, one per ensemble
    thin: int
    n_draws: int  # kept draws per walker (and per chain)
    starts: np.ndarray  # (E,) first kept step of each ensemble (its burn-in and what the common n cut)
    diagnostics: ConvergenceDiagnostics
    wall_s: float
    seed: int
    autocorr_multiple: float

    def _kept(self, e: int) -> slice:
        return slice(int(self.starts[e]), int(self.starts[e]) + self.n_draws * self.thin, self.thin)

    @property
    def walkers(self) -> int:
        return int(self.ensembles[0].chain.shape[1])

    @property
    def draws(self) -> np.ndarray:
        """Kept draws as (ensemble, draw, walker, d), steps in order."""
        return np.stack([r.chain[self._kept(e)] for e, r in enumerate(self.ensembles)])

    @property
    def samples(self) -> np.ndarray:
        """Kept draws as (chain = ensemble, draw = kept step x walkers + walker, d): the file's layout."""
        D = self.draws
        E, T, W, d = D.shape
        return D.reshape(E, T * W, d)

    @property
    def lp_samples(self) -> np.ndarray:
        """Log posterior of :attr:`samples`, (ensemble, draw)."""
        return np.stack([r.lp[self._kept(e)].ravel() for e, r in enumerate(self.ensembles)])

    @property
    def walker_of_draw(self) -> np.ndarray:
        """(ensemble, draw): the walker each draw of :attr:`samples` comes from."""
        return np.tile(np.arange(self.walkers), (len(self.ensembles), self.n_draws))

    @property
    def step_of_draw(self) -> np.ndarray:
        """(ensemble, draw): the emcee step (from 0, burn-in included) each draw of :attr:`samples` was taken at."""
        steps = self.starts[:, None] + self.thin * np.arange(self.n_draws)[None, :]
        return np.repeat(steps, self.walkers, axis=1)

    @property
    def acceptance_fraction(self) -> np.ndarray:
        return np.concatenate([np.asarray(r.acceptance_fraction) for r in self.ensembles])

    @property
    def tau(self) -> np.ndarray:
        """Largest integrated autocorrelation time per parameter over the ensembles."""
        return np.max(np.stack([r.tau for r in self.ensembles]), axis=0)

    @property
    def reached_target(self) -> bool:
        return all(r.converged for r in self.ensembles)

    @property
    def convergence_ok(self) -> bool:
        return self.diagnostics.ok

    @property
    def converged(self) -> bool:
        """Every ensemble reached its autocorrelation target and the cross-ensemble verdict passed."""
        return self.reached_target and self.convergence_ok

    @property
    def n_steps(self) -> int:
        return int(max(r.n_steps for r in self.ensembles))

    @property
    def burn(self) -> int:
        return int(np.max(self.starts))

    @property
    def history(self) -> list[dict]:
        return [{"ensemble": e, **h} for e, r in enumerate(self.ensembles) for h in r.history]

    def status_line(self) -> str:
        with warnings.catch_warnings():  # all-NaN diagnostics (far too few draws) print as nan
            warnings.simplefilter("ignore", RuntimeWarning)
            return self._status_line()

    def _status_line(self) -> str:
        rs = self.ensembles
        steps = sorted({r.n_steps for r in rs})
        tau_max = float(np.max(self.tau))
        short = min(r.n_steps / max(float(np.max(r.tau)), 1e-12) for r in rs)
        hit = sum(not r.converged for r in rs)
        target = "all reached the target" if not hit else f"{hit} hit max_steps first"
        state = "converged" if self.converged else "NOT converged"
        where = f"across {len(rs)} ensembles" if len(rs) > 1 else "one ensemble, its halves only"
        return (f"emcee: {len(rs)} ensemble(s) x {self.walkers} walkers, {'/'.join(map(str, steps))} steps, tau max "
                f"{tau_max:.1f} (shortest chain {short:.0f} tau, target {self.autocorr_multiple:g}: {target}); "
                f"acceptance {np.mean(self.acceptance_fraction):.2f}; thin {self.thin}, {self.n_draws} draws per "
                f"walker; {self.wall_s:.1f} s; {state} ({where}: R-hat max "
                f"{np.nanmax(self.diagnostics.rhat):.4f}, needs < {RHAT_MAX:g}; ESS bulk min "
                f"{np.nanmin(self.diagnostics.ess_bulk):.0f}, tail min {np.nanmin(self.diagnostics.ess_tail):.0f}, "
                f"need >= {ESS_MIN:g})")

    def summary(self) -> str:
        return self.status_line() + "\n" + self.diagnostics.table()


def combine_ensembles(results: list[Any], wall_s: float | None = None) -> EnsembleResult:
    """Common thinning, per-ensemble burn-in, the last n kept draws of each; and the diagnostic."""
    if not results:
        raise ValueError("no ensembles to combine")
    W = {r.chain.shape[1] for r in results}
    if len(W) != 1:
        raise ValueError(f"ensembles with different walker counts: {sorted(W)}")
    thin = int(min(r.thin for r in results))
    counts = [len(range(r.burn, r.n_steps, thin)) for r in results]
    n = int(min(counts))
    starts = np.array([r.burn + (c - n) * thin for r, c in zip(results, counts)], dtype=int)
    res = EnsembleResult(names=list(results[0].names), ensembles=list(results), thin=thin, n_draws=n, starts=starts,
                         diagnostics=None,  # type: ignore[arg-type]
                         wall_s=float(sum(r.wall_s for r in results) if wall_s is None else wall_s),
                         seed=int(results[0].seed), autocorr_multiple=float(results[0].autocorr_multiple))
    res.diagnostics = cross_ensemble_diagnostics(res.draws, res.names)
    return res


def add_to_inference_data(idata: Any, result: EnsembleResult) -> None:
    """Per-ensemble diagnostics and the cross-ensemble R-hat / ESS into ``sample_stats`` (variables over
    ``parameter`` and ``ensemble``) and the verdict into its attributes and the posterior's."""
    import xarray as xr

    ss = idata.sample_stats
    dg = result.diagnostics
    names = result.names
    E = len(result.ensembles)
    pc = {"parameter": names}
    ec = {"ensemble": np.arange(E)}
    epc = {"ensemble": np.arange(E), "parameter": names}
    cd = {"chain": ss.coords["chain"], "draw": ss.coords["draw"]}
    ss["walker"] = xr.DataArray(result.walker_of_draw, dims=["chain", "draw"], coords=cd,
                                attrs={"long_name": "the walker of the ensemble (chain) each draw comes from"})
    ss["step"] = xr.DataArray(result.step_of_draw, dims=["chain", "draw"], coords=cd,
                              attrs={"long_name": "the emcee step each draw was taken at (from 0, burn-in included)"})
    ss["rhat_across_ensembles"] = xr.DataArray(dg.rhat, dims=["parameter"], coords=pc, attrs={
        "long_name": "rank-normalised split R-hat across ensembles", "threshold": f"< {RHAT_MAX:g}"})
    ss["ess_bulk"] = xr.DataArray(dg.ess_bulk, dims=["parameter"], coords=pc, attrs={
        "long_name": "bulk ESS over all kept draws, from the ensembles' walker means", "threshold": f">= {ESS_MIN:g}"})
    ss["ess_tail"] = xr.DataArray(dg.ess_tail, dims=["parameter"], coords=pc, attrs={
        "long_name": "tail ESS (5 % / 95 % quantiles) over all kept draws", "threshold": f">= {ESS_MIN:g}"})
    ss["convergence_ok_parameter"] = xr.DataArray(dg.ok_per_parameter.astype(int), dims=["parameter"], coords=pc)
    rs = result.ensembles
    ss["ensemble_seed"] = xr.DataArray(np.array([r.seed for r in rs], dtype=np.int64), dims=["ensemble"], coords=ec)
    ss["ensemble_n_steps"] = xr.DataArray(np.array([r.n_steps for r in rs]), dims=["ensemble"], coords=ec)
    ss["ensemble_reached_target"] = xr.DataArray(np.array([int(r.converged) for r in rs]), dims=["ensemble"],
                                                 coords=ec, attrs={"long_name": "chain > autocorr_multiple tau"})
    ss["ensemble_first_kept_step"] = xr.DataArray(result.starts, dims=["ensemble"], coords=ec)
    ss["ensemble_acceptance"] = xr.DataArray(np.array([float(np.mean(r.acceptance_fraction)) for r in rs]),
                                             dims=["ensemble"], coords=ec)
    ss["ensemble_wall_s"] = xr.DataArray(np.array([r.wall_s for r in rs]), dims=["ensemble"], coords=ec)
    ss["ensemble_tau"] = xr.DataArray(np.stack([r.tau for r in rs]), dims=["ensemble", "parameter"], coords=epc,
                                      attrs={"long_name": "integrated autocorrelation time (steps)"})
    ss["ensemble_mean"] = xr.DataArray(dg.ensemble_mean, dims=["ensemble", "parameter"], coords=epc,
                                       attrs={"long_name": "mean of the ensemble's kept draws"})
    ss["ensemble_ess_bulk"] = xr.DataArray(dg.ensemble_ess_bulk, dims=["ensemble", "parameter"], coords=epc,
                                           attrs={"long_name": "bulk ESS within the ensemble alone"})
    verdict = {"convergence_ok": int(dg.ok), "ensembles": E, "rhat_max_threshold": RHAT_MAX,
               "ess_min_threshold": ESS_MIN, "convergence_rule": verdict_text(), "convergence_method": METHOD,
               "reached_autocorr_target": int(result.reached_target),
               "convergence_table": dg.table()}
    ss.attrs.update(verdict)
    idata.posterior.attrs.update({"chain_layout": CHAIN_LAYOUT, "convergence_ok": int(dg.ok), "ensembles": E,
                                  "rhat_across_ensembles": json.dumps(dict(zip(names, map(float, dg.rhat)))),
                                  "ess_bulk": json.dumps(dict(zip(names, map(float, dg.ess_bulk)))),
                                  "ess_tail": json.dumps(dict(zip(names, map(float, dg.ess_tail))))})


# ---- reading a posterior file back ---------------------------------------------------------------
def draws_by_ensemble(idata: Any, var: str) -> np.ndarray | None:
    """A posterior variable of ``idata`` as (ensemble, kept step, walker): a file of one chain per ensemble
    (:data:`CHAIN_LAYOUT`) reshaped by its ``walkers``, an earlier one (chains = walkers) grouped by
    ``sample_stats.chain_ensemble``; None for a file from before the ensembles (walkers only, one ensemble)."""
    ss = idata.sample_stats if "sample_stats" in idata.groups() else None
    if ss is None:
        return None
    x = np.asarray(idata.posterior[var].transpose("chain", "draw", ...).values, dtype=float)
    if x.ndim != 2:
        return None
    if idata.posterior.attrs.get("chain_layout") == CHAIN_LAYOUT:
        W = int(ss.attrs["walkers"])
        return x.reshape(x.shape[0], x.shape[1] // W, W) if x.shape[1] % W == 0 else None
    if "chain_ensemble" not in ss:
        return None
    ens = np.asarray(ss["chain_ensemble"].values, dtype=int)
    groups = [x[ens == e].T for e in np.unique(ens)]
    if len({g.shape for g in groups}) != 1:
        return None
    return np.stack(groups)


def summary_diagnostics(idata: Any, var_names: list[str]) -> dict[str, dict[str, float]]:
    """Cross-ensemble ``r_hat``, ``ess_bulk``, ``ess_tail`` and ``mcse_mean`` (sd / sqrt(ESS of the mean))
    of each scalar posterior variable; {} when the file has no ensembles recorded."""
    out: dict[str, dict[str, float]] = {}
    for v in var_names:
        x = draws_by_ensemble(idata, v)
        if x is None:
            continue
        dg = cross_ensemble_diagnostics(x[..., None], [v])
        ess_mean = _ess_of_mean(x)
        out[v] = {"r_hat": float(dg.rhat[0]), "ess_bulk": float(dg.ess_bulk[0]), "ess_tail": float(dg.ess_tail[0]),
                  "mcse_mean": float(np.std(x, ddof=1) / math.sqrt(ess_mean)) if ess_mean > 0 else float("nan")}
    return out
