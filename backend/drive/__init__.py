"""The drive side of the CAN contract: the reference drive (``countersteer drive``), its small
control API, and the conformance check of a drive (``countersteer drive-check``)."""
