"""Graph-Fourier spectrum of a policy's input sensitivity (the paper's "Spectral Density" analysis).

Pipeline:

1. **Graph** ([`knn_graph`][fourierpc.analysis.graph.knn_graph]): a k-nearest-neighbour graph of the
   cloud (``k = 8``) with Zelnik-Manor self-tuning weights ``w_ij = exp(-d_ij^2 / (s_i s_j))``, where ``s_i``
   is the distance from point ``i`` to its ``K``-th nearest neighbour (``K = 7``), symmetrised by union (an
   edge wherever either point is among the other's ``k`` nearest).
2. **Laplacian** ([`knn_laplacian`][fourierpc.analysis.graph.knn_laplacian]): the symmetric normalised
   ``L = I - D^-1/2 W D^-1/2``, eigenvalues in ``[0, 2]``.
3. **Saliency** ([`saliency`][fourierpc.analysis.spectrum.saliency]): the gradient of the predicted actions
   (summed over the chunk) with respect to every input point's coordinates, through the whole model
   including the point feature map.
4. **Spectrum** ([`saliency_spectrum`][fourierpc.analysis.spectrum.saliency_spectrum]): each saliency
   channel projected on the Laplacian's eigenvectors
   ([`graph_fourier_transform`][fourierpc.analysis.graph.graph_fourier_transform]); the energy
   (squared coefficients summed over the channels) is binned over ``[0, 2]`` per frame and averaged over
   frames.

Clouds of up to ``max_points`` points (2048 by default) get a dense eigendecomposition in float64; larger
clouds are first reduced to ``max_points`` points by farthest point sampling (the saliency is kept at the
selected points), and the result's ``method`` says so.

The graph and its transform are in [`fourierpc.analysis.graph`][fourierpc.analysis.graph]; the appendix's
sphere experiment in [`fourierpc.analysis.sphere`][fourierpc.analysis.sphere].
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from fourierpc._io import atomic_write_text
from fourierpc.analysis.graph import _as_points, bin_energy, graph_fourier_transform, knn_laplacian
from fourierpc.geometry import farthest_point_sample
from fourierpc.types import Observation

__all__ = [
    "SCHEMA",
    "Spectrum",
    "fixed_noise",
    "iter_samples",
    "policy_action_fn",
    "policy_spectrum",
    "read_spectra",
    "saliency",
    "saliency_spectrum",
    "spectrum_figure",
    "write_spectra",
]


SCHEMA = "fourierpc.spectrum/1"


"""The ``schema`` value of spectrum JSON files."""


# --------------------------------------------------------------------------------------------- spectra
@dataclass
class Spectrum:
    """Binned graph-Fourier spectrum of saliency clouds, averaged over frames.

    Attributes:
        label: Name shown in plots (e.g. a checkpoint or ``"FF"``).
        bin_edges: ``bins + 1`` edges over ``[0, 2]``.
        energy: Mean over frames of the per-frame energy in each bin.
        fraction_above_one: Mean over frames of the fraction of energy at eigenvalues above 1.
        total_energy: Mean over frames of the total energy (the squared saliency norm).
        num_frames: Number of frames averaged.
        num_points: Mean number of graph nodes per frame.
        method: How the spectra were computed (graph, eigensolver, subsampling).
        frame_energy: Per-frame bin energies ``[num_frames][bins]``.
    """

    label: str
    bin_edges: list[float]
    energy: list[float]
    fraction_above_one: float
    total_energy: float
    num_frames: int
    num_points: float
    method: str
    frame_energy: list[list[float]] = field(default_factory=list)

    @property
    def bin_centers(self) -> list[float]:
        """Centres of the bins."""
        return [0.5 * (a + b) for a, b in zip(self.bin_edges[:-1], self.bin_edges[1:])]

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form."""
        return asdict(self)

    @staticmethod
    def from_dict(data: Mapping[str, Any], where: str = "spectrum") -> Spectrum:
        """Rebuild from [`to_dict`][fourierpc.analysis.spectrum.Spectrum.to_dict] output.

        Args:
            data: The mapping.
            where: Location used in error messages.

        Returns:
            The spectrum.
        """
        names = [f for f in Spectrum.__dataclass_fields__ if f != "frame_energy"]
        missing = [n for n in names if n not in data]
        if missing:
            raise ValueError(f"{where}: missing key(s) {missing}")
        return Spectrum(**{n: data[n] for n in [*names, "frame_energy"] if n in data})


def saliency_spectrum(
    points: Sequence[Tensor],
    saliencies: Sequence[Tensor],
    bins: int = 20,
    k: int = 8,
    scale_k: int = 7,
    max_points: int = 2048,
    label: str = "",
) -> Spectrum:
    """Binned, frame-averaged graph-Fourier spectrum of saliency clouds.

    Args:
        points: Per-frame clouds ``[N_f, 3]`` (valid points only).
        saliencies: Per-frame saliency ``[N_f, C]`` at those points.
        bins: Number of eigenvalue bins over ``[0, 2]``.
        k: Graph neighbours.
        scale_k: Zelnik-Manor scale neighbour.
        max_points: Frames with more points are reduced to this many by farthest point sampling.
        label: Label of the result.

    Returns:
        The [`Spectrum`][fourierpc.analysis.spectrum.Spectrum].
    """
    if len(points) != len(saliencies) or len(points) == 0:
        raise ValueError(
            f"saliency_spectrum: need equally many (>0) clouds and saliencies, got {len(points)}, {len(saliencies)}"
        )
    frame_energy, frac, total, sizes, reduced = [], [], [], [], 0
    for f, (p, s) in enumerate(zip(points, saliencies)):
        p = _as_points(p, name=f"points[{f}]")
        s = s.reshape(s.shape[0], -1)
        if s.shape[0] != p.shape[0]:
            raise ValueError(f"saliency_spectrum: saliencies[{f}] has {s.shape[0]} rows, points[{f}] has {p.shape[0]}")
        if p.shape[0] > max_points:
            keep = farthest_point_sample(p[None].float(), max_points)[0]
            p, s = p[keep], s[keep]
            reduced += 1
        evals, coeffs = graph_fourier_transform(s, knn_laplacian(p, k=k, scale_k=scale_k, sparse=False))
        e = coeffs.square().sum(1)
        tot = float(e.sum())
        frame_energy.append(bin_energy(evals, coeffs, bins).cpu())
        frac.append(float(e[evals > 1.0].sum()) / tot if tot > 0 else 0.0)
        total.append(tot)
        sizes.append(p.shape[0])
    method = (
        f"dense float64 eigendecomposition of the symmetric normalised kNN Laplacian (k={k}, Zelnik-Manor K={scale_k})"
    )
    if reduced:
        method += f"; {reduced} of {len(points)} frames farthest-point subsampled to {max_points} points"
    stacked = torch.stack(frame_energy)
    return Spectrum(
        label=label,
        bin_edges=[2.0 * i / bins for i in range(bins + 1)],
        energy=stacked.mean(0).tolist(),
        fraction_above_one=float(sum(frac) / len(frac)),
        total_energy=float(sum(total) / len(total)),
        num_frames=len(points),
        num_points=float(sum(sizes) / len(sizes)),
        method=method,
        frame_energy=stacked.tolist(),
    )


# --------------------------------------------------------------------------------------------- saliency
def _reduce_actions(actions: Tensor, reduce: str | int | Callable[[Tensor], Tensor]) -> Tensor:
    if callable(reduce):
        return reduce(actions)
    if reduce == "sum":
        return actions.sum()
    if actions.ndim != 3:
        raise ValueError(f"saliency: reduce={reduce!r} needs action chunks [B, H, A], got {tuple(actions.shape)}")
    step = 0 if reduce == "first" else reduce
    if not isinstance(step, int) or not -actions.shape[1] <= step < actions.shape[1]:
        raise ValueError(f"saliency: reduce must be 'sum', 'first', a chunk index or a callable, got {reduce!r}")
    return actions[:, step].sum()


def saliency(
    f: Callable[[Observation], Tensor], obs: Observation, reduce: str | int | Callable[[Tensor], Tensor] = "sum"
) -> Tensor:
    """Saliency cloud: gradient of the predicted actions with respect to every input point's coordinates.

    Args:
        f: Any differentiable callable ``f(obs) -> actions`` (e.g. from
            [`policy_action_fn`][fourierpc.analysis.spectrum.policy_action_fn]); for a stochastic sampler its
            noise must be fixed (see [`fixed_noise`][fourierpc.analysis.spectrum.fixed_noise]).
        obs: The observation (its points are not modified).
        reduce: What is differentiated: ``"sum"`` (all actions of the chunk and batch), ``"first"`` (the first
            action of each chunk), a chunk index, or a callable ``actions -> scalar``.

    Returns:
        ``[B, N, 3]`` gradients in the points' dtype (zero at padding and where the output does not depend on a point).
    """
    pts = obs.points.detach().clone().requires_grad_(True)
    with torch.enable_grad():
        out = f(obs.replace(points=pts))
        if not isinstance(out, Tensor):
            raise TypeError(f"saliency: f must return a tensor of actions, got {type(out).__name__}")
        if not out.requires_grad:
            raise RuntimeError(
                "saliency: f's output carries no gradient; was it computed under torch.no_grad or "
                "torch.inference_mode? Use policy_action_fn(policy, goal) for a fourierpc Policy"
            )
        (grad,) = torch.autograd.grad(_reduce_actions(out, reduce), pts, allow_unused=True)
    if grad is None:
        grad = torch.zeros_like(pts)
    return (grad * obs.mask()[..., None]).detach()


def fixed_noise(f: Callable[[Observation], Tensor], seed: int = 0) -> Callable[[Observation], Tensor]:
    """Wrap ``f`` so that every call sees the same global random state (a fixed sampler noise).

    The global RNG is forked (restored after the call), so the caller's random stream is untouched.

    Args:
        f: The callable.
        seed: Seed set before each call.

    Returns:
        The wrapped callable.
    """

    def wrapped(obs: Observation) -> Tensor:
        devices = [obs.device.index or 0] if obs.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            torch.manual_seed(seed)
            return f(obs)

    return wrapped


def policy_action_fn(policy: nn.Module, goal: Sequence[str] | str, seed: int = 0) -> Callable[[Observation], Tensor]:
    """A differentiable ``obs -> raw action chunk`` function of a policy, with its sampler noise fixed.

    A fourierpc [`Policy`][fourierpc.policy.Policy] predicts under ``torch.inference_mode``; this runs the
    same computation (``sample`` with a generator seeded by ``seed``, then the action unnormaliser) with
    gradients. Any other object must have ``predict_action_chunk(obs, goal)``; a decorator-style
    ``inference_mode`` is unwrapped and the global RNG is seeded per call.

    Args:
        policy: The policy.
        goal: Goal text(s) passed with each observation.
        seed: Noise seed.

    Returns:
        ``f(obs) -> Tensor[B, H, A]``.
    """
    if hasattr(policy, "sample") and hasattr(policy, "action_norm"):

        def f(obs: Observation) -> Tensor:
            gen = torch.Generator(device=obs.device).manual_seed(seed)
            chunk = policy.action_norm.unnormalize(policy.sample(obs, goal, generator=gen).float())
            to_world = getattr(policy, "actions_to_ego", None)
            return to_world(chunk, obs, inverse=True) if to_world is not None else chunk

        return f
    if not hasattr(policy, "predict_action_chunk"):
        raise TypeError(f"policy_action_fn: {type(policy).__name__} has no predict_action_chunk(obs, goal)")
    raw = inspect.unwrap(type(policy).predict_action_chunk)
    return fixed_noise(lambda obs: raw(policy, obs, goal), seed)


def policy_spectrum(
    policy: nn.Module,
    samples: Iterable[tuple[Observation, str]],
    history: int = 1,
    seed: int = 0,
    reduce: str | int = "sum",
    label: str = "",
    **spectrum_kwargs: Any,
) -> Spectrum:
    """Spectrum of a policy's saliency over observation samples.

    Each sample's saliency is taken for its newest frame (the last of ``history``).

    Args:
        policy: The policy (see [`policy_action_fn`][fourierpc.analysis.spectrum.policy_action_fn]).
        samples: ``(obs, goal)`` pairs, ``obs`` with leading dimension ``history`` (one sample).
        history: Observation frames per sample.
        seed: Sampler noise seed.
        reduce: See [`saliency`][fourierpc.analysis.spectrum.saliency].
        label: Label of the result.
        **spectrum_kwargs: Passed to [`saliency_spectrum`][fourierpc.analysis.spectrum.saliency_spectrum].

    Returns:
        The spectrum.
    """
    clouds, grads = [], []
    for obs, goal in samples:
        if obs.batch_size != history:
            raise ValueError(f"policy_spectrum: each sample must hold history={history} frames, got {obs.batch_size}")
        g = saliency(policy_action_fn(policy, [goal], seed=seed), obs, reduce=reduce)
        n = int(obs.lengths[-1]) if obs.lengths is not None else obs.points.shape[1]
        clouds.append(obs.points[-1, :n].detach().cpu())
        grads.append(g[-1, :n].cpu())
    if not clouds:
        raise ValueError("policy_spectrum: got no samples")
    return saliency_spectrum(clouds, grads, label=label, **spectrum_kwargs)


# --------------------------------------------------------------------------------------------- output
def _is_baseline_label(label: str) -> bool:
    low = label.lower()
    return "no ff" in low or "no-ff" in low or "baseline" in low


def spectrum_figure(spectra: Sequence[Spectrum], normalize: bool = False, title: str | None = None) -> Any:
    """Plotly figure of binned spectra (log-scale energy over eigenvalue), one line per spectrum.

    Labels containing "no FF" or "baseline" are drawn dashed, like the paper's figure.

    Args:
        spectra: Spectra to overlay.
        normalize: Plot each spectrum's energy as a fraction of its total.
        title: Figure title.

    Returns:
        A ``plotly.graph_objects.Figure``.
    """
    import plotly.graph_objects as go

    fig = go.Figure()
    for s in spectra:
        y = s.energy
        if normalize:
            tot = sum(y) or 1.0
            y = [v / tot for v in y]
        fig.add_trace(
            go.Scatter(
                x=s.bin_centers,
                y=y,
                mode="lines+markers",
                name=f"{s.label} (above 1: {100 * s.fraction_above_one:.1f}%)",
                line=dict(dash="dash" if _is_baseline_label(s.label) else "solid"),
            )
        )
    fig.add_vline(x=1.0, line=dict(color="gray", dash="dot"))
    fig.update_layout(
        title=title or "Graph Fourier spectrum of the saliency",
        xaxis_title="eigenvalue of the normalised Laplacian",
        yaxis_title="fraction of energy" if normalize else "mean energy per bin",
        yaxis_type="log",
        template="plotly_white",
        legend=dict(orientation="h", y=-0.25),
    )
    return fig


def write_spectra(
    spectra: Sequence[Spectrum], out_dir: str | Path, name: str = "spectrum", include_plotlyjs: bool | str = True
) -> tuple[Path, Path]:
    """Write spectra as ``NAME.json`` and a plotly ``NAME.html`` (both atomically).

    Args:
        spectra: The spectra.
        out_dir: Output folder (created if missing).
        name: File stem.
        include_plotlyjs: ``True`` embeds plotly.js (about 3.5 MB, works offline); ``"cdn"`` links it.

    Returns:
        ``(json_path, html_path)``.
    """
    out_dir = Path(out_dir)
    doc = {"schema": SCHEMA, "spectra": [s.to_dict() for s in spectra]}
    json_path = atomic_write_text(out_dir / f"{name}.json", json.dumps(doc, indent=1) + "\n")
    html = spectrum_figure(spectra).to_html(include_plotlyjs=include_plotlyjs, full_html=True)
    html_path = atomic_write_text(out_dir / f"{name}.html", html)
    return json_path, html_path


def read_spectra(path: str | Path) -> list[Spectrum]:
    """Read spectra written by [`write_spectra`][fourierpc.analysis.spectrum.write_spectra].

    Args:
        path: The JSON file.

    Returns:
        The spectra.
    """
    data = json.loads(Path(path).read_text())
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise ValueError(f"{path}: key 'schema' must be {SCHEMA!r}")
    return [Spectrum.from_dict(s, where=f"{path}: spectra[{i}]") for i, s in enumerate(data.get("spectra", []))]


def iter_samples(loader: Any, history: int, limit: int) -> Iterator[tuple[Observation, str]]:
    """Yield up to ``limit`` single samples ``(obs with leading history, goal)`` from batches of a loader.

    Args:
        loader: Iterable of batch dicts (``"obs"`` with leading ``B * history``, ``"goal"``).
        history: Observation frames per sample.
        limit: Number of samples.

    Yields:
        ``(obs, goal)`` per sample.
    """
    count = 0
    for batch in loader:
        if not isinstance(batch, dict) or "obs" not in batch or "goal" not in batch:
            raise ValueError("spectrum: validation batches must be dicts with 'obs' and 'goal'")
        obs: Observation = batch["obs"]
        for i, goal in enumerate(batch["goal"]):
            if count >= limit:
                return
            yield obs[slice(i * history, (i + 1) * history)], goal
            count += 1
        if count >= limit:
            return
