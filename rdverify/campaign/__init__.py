"""Campaigns: bounded ``verify`` runs and open-ended ``hunt`` runs over the property suite.

Owns the worker pool, the run summaries, failure reports (JSON + Markdown), ``replay`` and the
regression corpus (``promote``).  May import :mod:`rdverify.suite` and the layers below it;
never the CLI.
"""
