"""The evaluation dashboard's charts: the result plots of an ``acevis eval`` folder as interactive
Plotly figures, built from its ``episodes.csv`` with the evaluation's own metrics
(:func:`acevis.eval.metrics.summarize`, what ``rates.png``, ``views.png`` and ``k_views.png`` are
drawn from), plus one point per episode (best quality against seed, by outcome) whose hover names
the seed and whose click opens the episode. Plots the evaluation wrote that are not rebuilt here
(``calibration.png``, ``threshold_sweep.png``, ...) are listed by :func:`other_plots` and shown as
they are.

Each point of the episode chart carries ``customdata`` ``"<policy> <seed>"``: the text the
dashboard's "open episode" box takes (:mod:`acevis.viewer.plot_clicks` types it there on a click).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from acevis.viewer.evaluation import EvalFolder

REBUILT = ("rates.png", "views.png", "k_views.png")
"""The plots of an evaluation folder the dashboard draws interactively."""
OUTCOME_COLOURS = {"success": "#2ca02c", "failure": "#d62728", "aborted": "#7f7f7f", "not_executable": "#9467bd",
                   "error": "#000000"}


def t_max_of(folder: EvalFolder) -> int:
    """The evaluation's view budget: config.json's ``t_max`` (or its loop's), else the most views taken."""
    cfg = folder.config
    for v in (cfg.get("t_max"), (cfg.get("identity", {}).get("loop", {}) or {}).get("t_max")):
        if isinstance(v, int | float) and v > 0:
            return int(v)
    return max([r.n_views for r in folder.rows] + [1])


def summaries(folder: EvalFolder) -> list[Any]:
    """The per-policy summaries (:class:`acevis.eval.metrics.PolicySummary`) the plots show."""
    from acevis.eval.metrics import summarize

    return summarize([r.raw for r in folder.rows], t_max_of(folder), folder.policies)


def _pct(x: float) -> float | None:
    return None if math.isnan(x) else 100.0 * x


def rates_figure(sums: list[Any]) -> Any:
    """SR / FR / AR per policy (%, 95 % Wilson intervals as error bars)."""
    import plotly.graph_objects as go

    fig = go.Figure()
    names = [s.policy for s in sums]
    for key, label, colour in (("sr", "SR", "#2ca02c"), ("fr", "FR", "#d62728"), ("ar", "AR", "#7f7f7f")):
        ivs = [getattr(s, key) for s in sums]
        y = [_pct(iv.value) for iv in ivs]
        plus = [None if iv.is_na else 100 * (iv.hi - iv.value) for iv in ivs]
        minus = [None if iv.is_na else 100 * (iv.value - iv.lo) for iv in ivs]
        fig.add_bar(name=label, x=names, y=y, marker_color=colour,
                    error_y={"type": "data", "array": plus, "arrayminus": minus},
                    customdata=[[s.n] for s in sums],
                    hovertemplate=f"%{{x}}: {label} %{{y:.1f}} %% of %{{customdata[0]}}<extra></extra>")
    fig.update_layout(title="Success / failure / abort rate per policy (95 % Wilson CI)", barmode="group",
                      yaxis_title="% of episodes", yaxis_range=[0, 105])
    return _compact(fig)


def views_figure(sums: list[Any], t_max: int) -> Any:
    """Distribution of the number of views per policy (% of its episodes)."""
    import plotly.graph_objects as go

    fig = go.Figure()
    ks = list(range(1, t_max + 1))
    for s in sums:
        fig.add_bar(name=f"{s.policy} (mean {s.views.value:.2f})", x=ks,
                    y=[100.0 * s.views_hist.get(k, 0) / max(1, s.n) for k in ks],
                    hovertemplate=f"{s.policy}: %{{y:.1f}} %% took %{{x}} views<extra></extra>")
    fig.update_layout(title="Distribution of the number of views", barmode="group",
                      xaxis_title="views taken (initial view included)", yaxis_title="% of episodes")
    return _compact(fig)


def k_views_figure(sums: list[Any]) -> Any:
    """k-views SR (solid) and success within k views (dotted) per policy, for k = 1..T_max."""
    import plotly.graph_objects as go

    fig = go.Figure()
    for s in sums:
        ks = list(range(1, len(s.k_views_sr) + 1))
        fig.add_scatter(name=s.policy, x=ks, y=[_pct(iv.value) for iv in s.k_views_sr], mode="lines+markers",
                        legendgroup=s.policy, hovertemplate=f"{s.policy}: k=%{{x}}: SR %{{y:.1f}} %%<extra></extra>")
        fig.add_scatter(name=f"{s.policy} within k", x=ks, y=[_pct(iv.value) for iv in s.within_k], mode="lines",
                        line={"dash": "dot"}, legendgroup=s.policy, showlegend=False,
                        hovertemplate=f"{s.policy}: success within %{{x}} views %{{y:.1f}} %%<extra></extra>")
    fig.update_layout(title="k-views SR (solid) and success within k views (dotted)",
                      xaxis_title="view budget k", yaxis_title="success rate (%)", yaxis_range=[0, 100])
    return _compact(fig)


def episodes_figure(folder: EvalFolder) -> Any:
    """One point per episode: best quality against seed, coloured by outcome (one trace each);
    hover names policy, seed, outcome and views; ``customdata`` is ``"<policy> <seed>"``."""
    import plotly.graph_objects as go

    fig = go.Figure()
    by: dict[str, list[Any]] = {}
    for r in folder.rows:
        by.setdefault(r.outcome or "?", []).append(r)
    for outcome, rows in by.items():
        fig.add_scatter(
            name=outcome, x=[r.seed for r in rows], y=[None if math.isnan(r.best_quality) else r.best_quality
                                                       for r in rows],
            mode="markers", marker={"color": OUTCOME_COLOURS.get(outcome, "#1f77b4"), "size": 7, "opacity": 0.75},
            customdata=[f"{r.policy} {r.seed}" for r in rows],
            text=[f"{r.policy} · seed {r.seed} · {r.outcome} · {r.n_views} views" for r in rows],
            hovertemplate="%{text}<br>best quality %{y:.3f}<br><i>click: open this episode</i><extra></extra>")
    fig.update_layout(title="Every episode: best quality by seed (click a point to open it)",
                      xaxis_title="seed", yaxis_title="best quality", hovermode="closest")
    return _compact(fig)


def _compact(fig: Any) -> Any:
    fig.update_layout(margin={"l": 50, "r": 10, "t": 40, "b": 40}, template="plotly_white",
                      legend={"orientation": "h", "y": -0.2})
    return fig


def figures(folder: EvalFolder) -> list[tuple[str, Any]]:
    """(name, Plotly figure) of every chart of the dashboard, episodes first."""
    if not folder.rows:
        return []
    sums = summaries(folder)
    return [("episodes", episodes_figure(folder)), ("rates", rates_figure(sums)),
            ("k_views", k_views_figure(sums)), ("views", views_figure(sums, t_max_of(folder)))]


def other_plots(folder: EvalFolder) -> list[Path]:
    """Every plot (``*.png``) the evaluation wrote into its folder that is not rebuilt here."""
    return sorted(p for p in folder.path.glob("*.png") if p.name not in REBUILT)
