"""The verification framework: properties, cases, contexts, the runner, profiles, the pytest plugin.

Owns what a property is (:class:`~rdverify.suite.property.Property`, its
:class:`~rdverify.suite.property.Outcome` and verdicts), the generated
:class:`~rdverify.suite.case.Case`, the memoised per-pipeline
:class:`~rdverify.suite.context.Context`, running a property under Hypothesis
(:mod:`~rdverify.suite.runner`), the settings profiles and the pytest plugin.  May import
:mod:`rdverify.pipelines`, :mod:`rdverify.solvers`, :mod:`rdverify.envs` and
:mod:`rdverify.core`; never the campaign tooling or the CLI.
"""
