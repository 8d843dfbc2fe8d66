"""Learned synergy spaces. Training (torch) lives in planner.synergy.train_cvae; the planner's
hot path uses the exported evaluators in planner.synergy.exported, which need numpy and CasADi only."""

from planner.synergy.exported import ExportedCVAE, load_synergy

__all__ = ["ExportedCVAE", "load_synergy"]
