"""Launchable experiment configs, one file per experiment."""
