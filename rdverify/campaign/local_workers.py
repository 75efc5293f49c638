"""The worker plugin of a ``--cluster local:N`` hunt: its worker processes ignore SIGINT.

Ctrl-C at a terminal sends SIGINT to the whole process group, and a LocalCluster's worker
processes are in the coordinator's group: without this they would die mid-slice (every slice
lost) instead of stopping cleanly when the coordinator sets the stop event.  Imported only where
``distributed`` is installed (:func:`rdverify.campaign.cluster.connect`).  A remote cluster's
workers are left alone: they are not in the coordinator's process group.
"""

from __future__ import annotations

import signal
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin


class IgnoreInterrupts(WorkerPlugin):
    """Make each worker process ignore SIGINT (set up on every worker, restarted ones included)."""

    name = "rdverify-ignore-sigint"

    def setup(self, worker: Any) -> None:
        """Called by the worker in its main thread when it starts or the plugin is registered."""
        signal.signal(signal.SIGINT, signal.SIG_IGN)
