"""Analysis: graph-Fourier spectrum of a policy's saliency, bootstrap IQM statistics and result reports.

* [`fourierpc.analysis.spectrum`][fourierpc.analysis.spectrum]: kNN graph Laplacian (Zelnik-Manor
  weights), graph Fourier transform, saliency clouds, binned spectra and the appendix's sphere experiment.
* [`fourierpc.analysis.stats`][fourierpc.analysis.stats]: the paper's bootstrap (seeds, then episodes per
  checkpoint, best checkpoint per seed; IQM and 95 % bounds over 50,000 simulated experiments).
* [`fourierpc.analysis.report`][fourierpc.analysis.report]: tables and bar charts from rollout JSON files.
* [`fourierpc.analysis.tolerance`][fourierpc.analysis.tolerance]: success-at-tolerance curves from the
  episodes' final distances.
"""

from fourierpc.analysis.graph import graph_fourier_transform, knn_graph, knn_laplacian
from fourierpc.analysis.report import Report, build_report, load_rollout, write_report
from fourierpc.analysis.spectrum import (
    Spectrum,
    policy_action_fn,
    policy_spectrum,
    saliency,
    saliency_spectrum,
    spectrum_figure,
    write_spectra,
)
from fourierpc.analysis.sphere import ToyPointNet, sphere_sensitivity
from fourierpc.analysis.stats import BootstrapResult, aggregate_bootstrap, bootstrap, bootstrap_iqm, significance
from fourierpc.analysis.tolerance import collect_metric, tolerance_curves, tolerance_figure

__all__ = [
    "BootstrapResult",
    "Report",
    "Spectrum",
    "ToyPointNet",
    "aggregate_bootstrap",
    "bootstrap",
    "bootstrap_iqm",
    "build_report",
    "collect_metric",
    "graph_fourier_transform",
    "knn_graph",
    "knn_laplacian",
    "load_rollout",
    "policy_action_fn",
    "policy_spectrum",
    "saliency",
    "saliency_spectrum",
    "significance",
    "spectrum_figure",
    "sphere_sensitivity",
    "tolerance_curves",
    "tolerance_figure",
    "write_report",
    "write_spectra",
]
