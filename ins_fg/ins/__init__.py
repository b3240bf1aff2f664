"""INS forward simulators, one module per INS type, plus shared aiding loops.

Issue 2 provides the strapdown INS (:mod:`.strapdown`); the platform types follow.
"""
