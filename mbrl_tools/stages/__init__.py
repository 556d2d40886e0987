"""Stages: the library behind each `mbrl` command; the only place that reads options and writes artifacts."""
