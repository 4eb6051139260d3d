"""formup dash: the operator's Textual dashboard (imported only by ``coordinator.commands.dash``).

``model`` is pure (no Textual): its snapshots are ``snapshot``'s SwarmViews, and ``topology`` names
their graph; ``source`` feeds it from Zenoh or a recorded mission; ``app``, ``screens``,
``widgets`` and ``plots`` (on ``canvas``, in ``style``'s palette) draw it.
"""
