"""Looking at a run: Rerun and Foxglove, live or from an MCAP log (:mod:`nashnet.recorder` makes it).

* :mod:`.replay`        -- MCAP log(s) to a Rerun recording (:func:`replay`; ``nashnet replay``).
* :mod:`.live`          -- live Rerun streaming from the recorder (``--rerun spawn|save|connect``).
* :mod:`.entities`      -- the Rerun entities of a run, shared by replay and live streaming.
* :mod:`.blueprint`     -- the default Rerun layout of those entities.
* :mod:`.foxglove_live` -- the live Foxglove WebSocket server (``--foxglove``).

Nothing is imported here: the recorder loads a live view only when one is asked for.
"""
