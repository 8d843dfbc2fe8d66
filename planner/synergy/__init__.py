"""Learned synergy spaces. Training (torch) lives in planner.synergy.train_cvae; the planner's
hot path uses the exported evaluators in planner.synergy.exported, which need numpy and CasADi only."""

from planner.synergy.exported import SYNERGY_NAMES, ExportedCVAE, load_synergy

__all__ = ["SYNERGY_NAMES", "ExportedCVAE", "load_synergy"]
