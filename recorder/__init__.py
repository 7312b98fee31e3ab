"""Recording a run: what crossed the network, to MCAP. Looking at it is :mod:`nashnet.display`.

* :mod:`.process`   -- the recorder process (:func:`run_recorder`; ``nashnet recorder``): the
  run's wire bytes to a spool while it is on, the JSON record from it when it ends.
* :mod:`.mcap_log`  -- MCAP writer and reader (:class:`McapLogWriter`, :func:`read_log`,
  :func:`check`, :func:`run_metadata`); reads every complete chunk of a truncated file.
* :mod:`.transcode` -- wire bytes <-> JSON with a JSON Schema per record kind, exactly.
* :mod:`.export`    -- one MCAP log in the other encoding (``nashnet export``; the record from a spool).
* :mod:`.signing`   -- the recorder's signature over its file, and its check.
* :mod:`.synthetic` -- a protocol-exact synthetic run (and a publisher process) for tests and benches.

Nothing is imported here, so that ``import nashnet.recorder.process`` does not load Rerun.
"""
