"""Readers and writers, one module per format. Estimators know nothing of files."""
