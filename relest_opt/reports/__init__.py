"""Report writers, one per folder of ``reports/``: :mod:`~relest_opt.reports.paper`,
:mod:`~relest_opt.reports.backends`, :mod:`~relest_opt.reports.performance` and
:mod:`~relest_opt.reports.estimators`. Each has ``write(out, ...) -> list[Path]`` and reads
results (records of a store, or the public ``relest_opt`` API), never solver internals;
:mod:`~relest_opt.reports.common` holds their shared Markdown and figure helpers."""
