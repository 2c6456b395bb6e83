"""Shared fixtures. Fixtures that start anything yield it and always tear it down."""
