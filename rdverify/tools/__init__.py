"""Tools on top of the library: the benchmark (``bench``) and the paper's figures (``reproduce``).

May import every layer below the CLI (:mod:`rdverify.campaign`, :mod:`rdverify.suite`,
:mod:`rdverify.pipelines`, :mod:`rdverify.envs`, :mod:`rdverify.solvers`,
:mod:`rdverify.core`); never the CLI.
"""
