"""Evaluation: a spec (``spec``), the data an evaluator takes and returns (``types``), the
evaluators by spec (``registry``; ``interface`` is the public path of all three) and the
backends: MJX (``mjx``, ``rollout``, ``queue``), native MuJoCo (``native``), fitness functions
(``function``)."""
