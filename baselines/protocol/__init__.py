"""The evaluation protocol, apart from the jobs that use it: episodes and their metrics
(``episodes``, ``rollout``), the score (``scoring``), policies by name (``policies``), the results
store (``store``) and the board's outputs (``report``, ``outputs``)."""
