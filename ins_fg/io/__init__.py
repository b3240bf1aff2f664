"""Input and output: MCAP voyage logs (:mod:`.mcap_log`), atomic file writes (:mod:`.atomic`)."""
