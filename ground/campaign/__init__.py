"""``tandem-gcs campaign``: a scenario matrix flown case by case (docs/campaigns.md).

``cli`` its arguments (cheap to import: the CLI builds its parser from it), ``runner`` the
campaign (local jobs or Dask), ``spec`` the file and its validation, ``config`` a case's config
texts, ``run`` one case on a worker (warm or fresh stack), ``flight`` the stack and flight calls
a case makes, ``rows`` which columns a case determines, ``results`` the table, ``report`` the
report.
"""
