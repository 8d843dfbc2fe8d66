"""Regrasp planning in a learned synergy space: hand -> synergy -> planner -> validator -> service."""
