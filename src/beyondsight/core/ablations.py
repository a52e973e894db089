"""The paper's ablation rows as model switches, importable without torch (the CLI's choices)."""

from __future__ import annotations

#: ablation name -> model switches (paper Table "Ablation study"; all off is SparseDrive).
ABLATIONS: dict[str, dict[str, bool]] = {
    "baseline": dict(temporal_prior=False, posterior_fusion=False, unobs_supervision=False, observability_head=False),
    "prior": dict(temporal_prior=True, posterior_fusion=False, unobs_supervision=False, observability_head=False),
    "prior-fusion": dict(temporal_prior=True, posterior_fusion=True, unobs_supervision=False, observability_head=False),
    "prior-fusion-unobs": dict(temporal_prior=True, posterior_fusion=True, unobs_supervision=True, observability_head=False),
    "beyondsight": dict(temporal_prior=True, posterior_fusion=True, unobs_supervision=True, observability_head=True),
}  # fmt: skip
