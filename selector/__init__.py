"""Pinning-set selection for cooperative secondary control (Talebi et al., Sections III-IV)."""
