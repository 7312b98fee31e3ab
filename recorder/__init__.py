"""Recording a run and looking at it.

* :mod:`.mcap_log`  -- MCAP writer and reader (:class:`McapLogWriter`, :func:`read_log`,
  :func:`check`, :func:`run_metadata`); reads every complete chunk of a truncated file.
* :mod:`.process`   -- the recorder process (:func:`run_recorder`; ``nashnet recorder``).
* :mod:`.live`      -- live Rerun streaming from the recorder (``--rerun spawn|save|connect``).
* :mod:`.replay`    -- MCAP log(s) to a Rerun recording (:func:`replay`; ``nashnet replay``).
* :mod:`.entities`  -- the Rerun entities of a run, shared by replay and live streaming.
* :mod:`.blueprint` -- the default Rerun layout of those entities.
* :mod:`.synthetic` -- a protocol-exact synthetic run (and a publisher process) for tests and benches.

Nothing is imported here, so that ``import nashnet.recorder.process`` does not load Rerun.
"""
