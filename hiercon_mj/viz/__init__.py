"""Seeing runs: matplotlib figures, the meshcat live view and replay, offscreen MuJoCo video.

Modules (imported on use; importing this package imports nothing heavy):

* :mod:`hiercon_mj.viz.live` — :class:`~hiercon_mj.viz.live.LiveView`, the throttled passive observer
  for ``hiercon run --view`` (``on_plan`` / ``on_mpc`` / ``update`` / ``on_message`` / ``flush`` /
  ``close``), and :class:`~hiercon_mj.viz.live.LogTee`, a run-log writer that also feeds a view.
* :mod:`hiercon_mj.viz.replay` — :class:`~hiercon_mj.viz.replay.Replay` (``hiercon view RUN_DIR``),
  :func:`~hiercon_mj.viz.replay.export_html` (``hiercon view RUN_DIR --html FILE``).
* :mod:`hiercon_mj.viz.video` — :func:`~hiercon_mj.viz.video.render_video` (``hiercon video RUN_DIR``),
  :class:`~hiercon_mj.viz.video.FrameRenderer`.
* :mod:`hiercon_mj.viz.timeline` — a run log resampled on a frame clock (shared by replay and video).
* :mod:`hiercon_mj.viz.scene` — the meshcat scene: robots' geometry read from the compiled MuJoCo model.
* :mod:`hiercon_mj.viz.server` — a meshcat server bound to 127.0.0.1, a zmq client with timeouts and
  batching.
* :mod:`hiercon_mj.viz.synthetic` — a closed-form synthetic run directory for the viewers' tests.
* :mod:`hiercon_mj.viz.figures` — the run's matplotlib figures (written by the runtime).
"""
