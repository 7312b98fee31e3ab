"""Figures laid out like the paper's, with matplotlib (the optional ``plot`` extra, imported
only here and only when a figure is drawn). Each ``fig_<name>`` takes an Experiment and
returns a matplotlib Figure; the runner saves it."""
from __future__ import annotations


import numpy as np

from ..core.schedule import network_intervals

ERR_LABEL = r"relative error $\|\mathbf{x}-\mathbf{1}\otimes x^*\| / \|\mathbf{1}\otimes x^*\|$"


class MissingPlotExtra(RuntimeError):
    """matplotlib is not installed."""


def pyplot():
    try:
        import matplotlib
    except ImportError:
        raise MissingPlotExtra("figures need matplotlib: pip install -e '.[plot]' "
                               "(or pip install 'matplotlib>=3.8')") from None
    matplotlib.use("Agg")  # files only, never a window
    import matplotlib.pyplot as plt
    return plt


def _times(run):
    t, X = run.sim.trajectory
    return t, X


def _owner_cols(sc):
    return [int(sc.game.offsets[i]) for i in range(sc.N)]


def _colors(n):
    import matplotlib
    cmap = matplotlib.colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(k % cmap.N) for k in range(n)]


def actions(ax, run, title=None):
    """Each player's own action x^i_i(t) against the NE x*_i (dashed)."""
    t, X = _times(run)
    sc = run.scenario
    for i, (c, col) in enumerate(zip(_owner_cols(sc), _colors(sc.N))):
        ax.plot(t, X[:, i, c], color=col, lw=1.4, label=f"$x_{{{i + 1}}}$")
        ax.axhline(run.sim.ne[c], color=col, ls="--", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"action $x_i^i(t)$ (dashed: $x^*_i$)")
    ax.set_title(title or run.label, fontsize=10)
    ax.legend(fontsize=7, ncol=2 if sc.N > 5 else 1, loc="best")
    ax.grid(alpha=0.3)


def estimates(ax, run, title=None):
    """All estimates x^i_j(t), coloured by the estimated player j; the NE dashed."""
    t, X = _times(run)
    sc = run.scenario
    cols = _colors(sc.game.n)
    for j in range(sc.game.n):
        for i in range(sc.N):
            ax.plot(t, X[:, i, j], color=cols[j], lw=0.8, alpha=0.75,
                    label=f"$x^i_{{{j + 1}}}$, i = 1..{sc.N}" if i == 0 else None)
        ax.axhline(run.sim.ne[j], color="k", ls="--", lw=0.6)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"estimates $x^i_j(t)$")
    ax.set_title(title or "all estimates $x^i_j(t)$ (dashed: $x^*_j$)", fontsize=10)
    ax.legend(fontsize=7, ncol=min(sc.game.n, 5), loc="best")
    ax.grid(alpha=0.3)


# curves drawn later are thinner and dashed, so one that coincides with an earlier one stays visible
STYLES = (("-", 2.6), ("--", 1.9), ("-.", 1.5), ((0, (1, 1.2)), 1.5), ((0, (5, 1, 1, 1, 1, 1)), 1.2))


def band_label(run, label=None) -> str:
    """The run's label, and with a Monte-Carlo band (run.band) its K-seed numbers beneath."""
    from .experiments import band_text
    label = label or run.label
    return f"{label} (seed 1)\n{band_text(run.band)}" if getattr(run, "band", None) else label


def errors(ax, runs, labels=None, title=None, tol=1e-6):
    for k, run in enumerate(runs):
        ls, lw = STYLES[k % len(STYLES)]
        ax.semilogy(run.sim.t, np.maximum(run.sim.error, 1e-17), ls=ls, lw=lw,
                    label=band_label(run, labels[k] if labels else None))
    ax.axhline(tol, color="grey", ls=":", lw=1, label=f"{tol:g}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ERR_LABEL, fontsize=8)
    ax.set_title(title or "relative error (log scale)", fontsize=10)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)


def timeline(ax, run, title=None):
    """Denial intervals per channel (one row an edge [i, j]: i receives from j)."""
    sc = run.scenario
    edges = sc.edge_index()
    for row, e in enumerate(edges):
        spans = [(iv.start, iv.duration) for iv in sc.schedule.on_edge(e)]
        ax.broken_barh(spans, (row - 0.4, 0.8), color="tab:red")
    ax.set_yticks(range(len(edges)), [f"[{i}, {j}]" for i, j in edges], fontsize=7)
    ax.set_ylim(-0.7, len(edges) - 0.3)
    ax.set_xlim(0, sc.duration)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("channel [i, j]")
    net = network_intervals(sc.schedule)
    share = sum(d for _, d in net) / sc.duration
    ax.set_title(title or f"DoS attacks per channel (red: denied; {len(net)} attacks, "
                 f"{100 * share:.0f} % of the time)", fontsize=10)


def digraph(ax, graph, title=None):
    """The digraph on a circle; an arrow j -> i for each edge [i, j] (i receives from j)."""
    N = graph.N
    ang = np.pi / 2 - 2 * np.pi * np.arange(N) / N
    P = np.c_[np.cos(ang), np.sin(ang)]
    for i, j in graph.edges:
        ax.annotate("", xy=P[i], xytext=P[j],
                    arrowprops=dict(arrowstyle="-|>", lw=0.9, color="0.3", shrinkA=9, shrinkB=9,
                                    connectionstyle="arc3,rad=0.12"))
    ax.scatter(P[:, 0], P[:, 1], s=260, color="white", edgecolor="k", zorder=3)
    for k in range(N):
        ax.text(*P[k], str(k + 1), ha="center", va="center", fontsize=8, zorder=4)
    ax.set_xlim(-1.35, 1.35)
    ax.set_ylim(-1.35, 1.35)
    ax.set_aspect("equal")
    ax.axis("off")
    if title:
        ax.set_title(title, fontsize=9)


# -------------------------------------------------------------------- per experiment

def _fig(plt, w, h, title):
    fig = plt.figure(figsize=(w, h), layout="constrained")
    fig.suptitle(title, fontsize=12)
    return fig


def fig_motivating(exp, plt):
    fig = _fig(plt, 11, 9.5, "Motivating example: Nash-Cournot game, 6 firms (Figs. 2-3)")
    gs = fig.add_gridspec(3, 3)
    digraph(fig.add_subplot(gs[0, 0]), exp.runs[0].scenario.graph, "undirected ring (each link both ways)")
    for k, pos in enumerate([gs[0, 1], gs[0, 2], gs[1, 0], gs[1, 1]]):
        actions(fig.add_subplot(pos), exp.runs[k], f"({'abcdefgh'[k]}) {exp.runs[k].label}")
    timeline(fig.add_subplot(gs[1, 2]), exp.runs[-1], "DoS attacks per channel (red: denied)")
    errors(fig.add_subplot(gs[2, :]), exp.runs)
    return fig


def _fig5(exp, plt, title):
    run = exp.runs[0]
    fig = _fig(plt, 10, 10, title)
    gs = fig.add_gridspec(3, 1, height_ratios=[1, 1.4, 1])
    timeline(fig.add_subplot(gs[0]), run)
    estimates(fig.add_subplot(gs[1]), run)
    errors(fig.add_subplot(gs[2]), [run], title="(c) relative error of all players' estimates (log scale)")
    return fig


def fig_energy(exp, plt):
    return _fig5(exp, plt, "Energy game under DoS, kappa = 10 (Fig. 6): (a) attacks, (b) estimates, (c) error")


def fig_nonquadratic(exp, plt):
    return _fig5(exp, plt, "Non-quadratic game, Example 2 (Fig. 12): (a) attacks, (b) estimates, (c) error")


def fig_comparison(exp, plt):
    fig = _fig(plt, 12, 7.5, "Resilient law vs the baselines under the same DoS (Fig. 7)")
    gs = fig.add_gridspec(2, len(exp.runs))
    for k, run in enumerate(exp.runs):
        actions(fig.add_subplot(gs[0, k]), run, f"({'abcdefgh'[k]}) {run.label}")
    errors(fig.add_subplot(gs[1, :]), exp.runs)
    return fig


def fig_gain(exp, plt):
    fig = _fig(plt, 12, 8, "Controller gain kappa, energy game under DoS (Fig. 8)")
    n = len(exp.runs)
    gs = fig.add_gridspec(2, n)
    for k, run in enumerate(exp.runs):
        actions(fig.add_subplot(gs[0, k]), run)
    errors(fig.add_subplot(gs[1, :]), exp.runs)
    return fig


def fig_players(exp, plt):
    fig = _fig(plt, 12, 8, "Number of players on a directed cycle, b_i = 5 i + 5 (Fig. 9)")
    gs = fig.add_gridspec(2, 3, height_ratios=[1, 1.5])
    for k, run in enumerate(exp.runs):
        digraph(fig.add_subplot(gs[0, k]), run.scenario.graph, f"(a) cycle digraph, {run.label}")
    ax = fig.add_subplot(gs[1, :2])
    for k, run in enumerate(exp.runs):
        ls, lw = STYLES[k % len(STYLES)]
        ax.plot(run.sim.t, run.sim.error, ls=ls, lw=lw, label=run.label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ERR_LABEL, fontsize=8)
    ax.set_title("(b) relative error", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    errors(fig.add_subplot(gs[1, 2]), exp.runs, [r.label for r in exp.runs], "(c) its logarithmic curve")
    return fig


def fig_topology(exp, plt):
    fig = _fig(plt, 12, 7, "Network topology, energy game under DoS (Fig. 10)")
    n = len(exp.runs)
    gs = fig.add_gridspec(2, n, height_ratios=[1.6, 1])
    errors(fig.add_subplot(gs[0, :]), exp.runs, title="(a) relative error (log scale); legend: lambda2 of each digraph")
    for k, run in enumerate(exp.runs):
        digraph(fig.add_subplot(gs[1, k]), run.scenario.graph, run.label.split(":")[0] +
                f"\n{len(run.scenario.graph.edges)} links, $\\lambda_2$ = {run.scenario.graph.lambda2:.4f}")
    return fig


def fig_attacks(exp, plt):
    fig = _fig(plt, 12, 9, f"Attack frequency and duration, kappa = {exp.runs[0].theory.kappa:g} (Fig. 11)")
    gs = fig.add_gridspec(3, 2, height_ratios=[1, 1.2, 1])
    for k, run in enumerate(exp.runs):
        th = run.theory
        net = network_intervals(run.scenario.schedule)
        timeline(fig.add_subplot(gs[0, k]), run,
                 f"({'ab'[k]}) {run.label}: Tf = {th.Tf:.3g} {'>' if th.frequency_ok else '<='} "
                 f"Tf_min = {th.Tf_min:.3g}, Ta = {th.Ta:.3g} {'>' if th.duration_ok else '<='} "
                 f"Ta_min = {th.Ta_min:.3g} (mu = {th.mu:g})\n{len(net)} attacks; some channel denied "
                 f"{100 * sum(d for _, d in net) / run.scenario.duration:.0f} % of the time")
        actions(fig.add_subplot(gs[1, k]), run, f"players' actions, {run.label}")
    errors(fig.add_subplot(gs[2, :]), exp.runs)
    return fig


def fig_lossmap(exp, plt):
    import matplotlib.colors as mcolors

    d = exp.data
    P, D = d["periods"], d["duties"]
    root = _fig(plt, 15, 10.4, f"Convergence-loss map: energy game, kappa = {d['kappa']:g}, every channel denied "
               f"on [mP, mP + duty P) (P and duty P whole numbers of steps)")
    top, fig = root.subfigures(2, 1)
    exact_rate_panels(top, d, plt)
    fig.suptitle(f"(b) the horizon threshold: relative error at t = {d['horizon']:g} s", fontsize=11)
    axes = fig.subplots(1, len(d["errors"]), sharey=True)
    # blue below the tolerance 1e-6 (converged), red above: the centre of the scale is the tolerance
    norm = mcolors.TwoSlopeNorm(vmin=-16, vcenter=-6, vmax=1)
    im = None
    lo = D[0] - 0.5 * (D[1] - D[0])
    for ax, (label, err) in zip(axes, d["errors"].items()):
        L = np.log10(np.clip(np.where(np.isfinite(err), err, 10.0), 1e-16, 10.0))
        im = ax.pcolormesh(P, D, L, norm=norm, cmap="RdBu_r", shading="nearest")
        if (L < -6).any() and (L >= -6).any():
            cs = ax.contour(P, D, L, levels=[-6], colors="k", linewidths=1.8, linestyles="solid")
            ax.clabel(cs, fmt={-6: "1e-6"}, fontsize=8)
        ax.axhspan(lo, d["duty_max"], facecolor="none", edgecolor="k", hatch="///", lw=0)
        ax.axhline(d["duty_max"], color="k", ls="--", lw=1.5)
        ax.set_xscale("log")
        ax.set_ylim(lo, D[-1] + 0.5 * (D[1] - D[0]))
        ax.set_xlabel("attack period P (s)")
        conv = int((err < 1e-6).sum())
        ax.set_title(f"{label}: 1e-6 reached on {conv}/{err.size} cells", fontsize=10)
    axes[0].set_ylabel("duty (fraction of time every channel is denied)")
    axes[0].plot([], [], color="k", lw=1.8, label="1e-6 contour (converged: blue side)")
    axes[0].fill_between([], [], facecolor="none", edgecolor="k", hatch="///",
                         label=f"Theorem 1's region: duty < {d['duty_max']:.3f}")
    axes[0].legend(fontsize=8, loc="upper left", framealpha=0.9)
    cb = fig.colorbar(im, ax=axes, shrink=0.9)
    cb.set_label("log10 relative error at the horizon")
    return root


def exact_rate_panels(fig, d, plt):
    """The loss map's exact view: -ln(rho)/P per cell and law (nashnet.core.exact), the rho = 1
    boundary, the theorem's band, and the degenerate (blackout) cells crossed out."""
    import matplotlib.colors as mcolors

    P, D, ex = d["periods"], d["duties"], d["exact"]
    fig.suptitle("(a) exact asymptotic rate -ln(rho)/P of the Euler loop's period map (1/s; no horizon)",
                 fontsize=11)
    laws = list(d["errors"])
    axes = fig.subplots(1, len(laws), sharey=True)
    rates = np.concatenate([ex[k]["exact_rate"].ravel() for k in laws[:2]])
    vmax = max(float(np.nanmax(rates)), 1e-3)
    norm = mcolors.TwoSlopeNorm(vmin=-vmax, vcenter=0.0, vmax=vmax)
    lo = D[0] - 0.5 * (D[1] - D[0])
    bad = np.array([bool(c[2]) for c in ex["cells"]]).reshape(len(D), len(P))
    PP, DD = np.meshgrid(P, D)
    im = None
    for ax, label in zip(axes, laws):
        e = ex[label]
        L = e["log_rho"]
        orbit = np.isfinite(e["orbit_min"]).any() and np.nanmin(e["orbit_min"]) > 1e-9
        if orbit:  # no common fixed point: what matters is how far its limit cycle sits from the NE
            om = ax.pcolormesh(P, D, np.log10(e["orbit_min"]), cmap="Reds", shading="nearest")
            fig.colorbar(om, ax=ax, shrink=0.9, pad=0.01).set_label(
                "log10 of the orbit's closest relative error to the NE", fontsize=8)
        else:
            im = ax.pcolormesh(P, D, np.clip(e["exact_rate"], -vmax, vmax), norm=norm, cmap="RdBu",
                               shading="nearest")
        if (L < 0).any() and (L >= 0).any():
            ax.contour(P, D, L, levels=[0.0], colors="k", linewidths=1.8)
        ax.axhspan(lo, d["duty_max"], facecolor="none", edgecolor="k", hatch="///", lw=0)
        ax.axhline(d["duty_max"], color="k", ls="--", lw=1.5)
        ax.plot(PP[bad], DD[bad], "kx", ms=7)
        ax.set_xscale("log")
        ax.set_ylim(lo, D[-1] + 0.5 * (D[1] - D[0]))
        ax.set_xlabel("attack period P (s)")
        n = int(e["converges"].sum())
        marg = int((np.abs(L) <= 1e-9).sum())
        title = f"{label}: rho < 1 on {n}/{L.size} cells" + (f"\nrho = 1 (marginal) on {marg}" if marg else "") + \
            (f", rho > 1 on {int((L > 1e-9).sum())}" if (L > 1e-9).any() else "")
        if orbit:
            title = (f"{label}: rho < 1 on {n}/{L.size}, but to a periodic orbit\n"
                     f"{np.nanmin(e['orbit_min']):.1e} (closest, colour) to {np.nanmax(e['orbit_max']):.2f} from the NE")
        ax.set_title(title, fontsize=10)
    axes[0].set_ylabel("duty (fraction of time every channel is denied)")
    axes[0].plot([], [], color="k", lw=1.8, label="rho = 1, where the grid crosses it (blue: rho < 1)")
    axes[0].plot([], [], "kx", label="degenerate: blackout at step level")
    axes[0].fill_between([], [], facecolor="none", edgecolor="k", hatch="///",
                         label=f"Theorem 1's region: duty < {d['duty_max']:.3f}")
    axes[0].legend(fontsize=8, loc="upper right", framealpha=0.9)
    cb = fig.colorbar(im, ax=[a for a, k in zip(axes, laws) if not (np.isfinite(ex[k]["orbit_min"]).any()
                                                                 and np.nanmin(ex[k]["orbit_min"]) > 1e-9)],
                      shrink=0.9)
    cb.set_label("-ln(rho)/P (1/s)")


def fig_worst(exp, plt):
    """Per scenario: the worst decay rate found per law, the bundled schedule's, and the theorem's
    guarantee (eta / 2) where its conditions hold."""
    res = exp.data["results"]
    scen = list(dict.fromkeys(r["scenario"] for r in res))
    fig = _fig(plt, 11, 4.8, "The worst schedule found within the bounds, per law (nashnet worst)")
    axes = fig.subplots(1, len(scen))
    for ax, name in zip(np.atleast_1d(axes), scen):
        rs = [r for r in res if r["scenario"] == name]
        x = np.arange(len(rs))
        w = 0.38
        ax.bar(x - w / 2, [r["bundled_decay_rate"] or 0 for r in rs], w, color="tab:blue", label="bundled schedule")
        ax.bar(x + w / 2, [r["decay_rate"] or 0 for r in rs], w, color="tab:red", label="worst found")
        for k, r in enumerate(rs):
            ax.text(k + w / 2, (r["decay_rate"] or 0), f"{r['decay_rate']:.4f}" if r["decay_rate"] is not None
                    else "none", ha="center", va="bottom", fontsize=8)
            if r["guaranteed_rate"] is not None:
                ax.hlines(r["guaranteed_rate"], k - w, k + w, color="k", ls="--", lw=1.5,
                          label="theorem's guarantee eta/2" if k == 0 else None)
        ax.set_xticks(x, [f"{r['law']}\n({r['switching']})" if r["law"] == "resilient" else r["law"] for r in rs])
        ax.set_ylabel("decay rate of the relative error (1/s)")
        g = rs[0]["guaranteed_rate"]
        ax.set_title(f"{name}: N0 = {rs[0]['bounds']['N0']:g}, Tf = {rs[0]['bounds']['Tf']:g}, T0 = "
                     f"{rs[0]['bounds']['T0']:g}, Ta = {rs[0]['bounds']['Ta']:g}\n"
                     + ("theorem: no guarantee (its conditions fail)" if g is None else
                        f"theorem: eta/2 = {g:.4f} 1/s"), fontsize=9)
        ax.legend(fontsize=8, loc="lower right")
        ax.grid(alpha=0.3, axis="y")
    return fig


def save_figure(exp, path) -> str:
    """Draw ``exp`` with the figure function its registry entry names (experiments.EXPERIMENTS)."""
    from .experiments import EXPERIMENTS

    plt = pyplot()
    fig = EXPERIMENTS[exp.name].draw(exp, plt)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return str(path)
