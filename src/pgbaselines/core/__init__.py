"""The floor every layer stands on: the one user-error type (``errors``), the one write path
(``atomic_io``), strict config building (``config_tools``) and the size limits of everything read
(``limits``). It imports no other part of the suite, so ``envs``, ``baselines`` and the suite
share it without an import pointing upwards."""
