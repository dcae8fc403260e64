"""Freeze frames: the frames of a drive around each raise of a fault, kept on disk.

``capture`` keeps, per drive, a bounded ring of its frames (its COB-IDs and
SYNC), checkpoints of its judging state (``state``: the file's state header,
from which ``replay`` judges exactly as the daemon did) and the windows still
open around recent raises; it does no I/O and runs on every frame.  ``store``
writes a window as a candump ``.log`` under the state directory's
``freeze/``, bounded in files and bytes, on ``writer``'s thread.
``recorder`` joins them for the daemon and replay.
"""
