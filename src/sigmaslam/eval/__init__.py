"""Evaluation: error metrics and consistency tests (:mod:`.metrics`) and shared figures (:mod:`.plots`)."""
