"""Thin command modules of ``noe`` for the models layer, one per command."""
