"""Results: typed records of what a solve finds (:mod:`~hexopt.results.records`), the
``solution.json`` document built from them (:mod:`~hexopt.results.schema`), and atomic
files on disk (:mod:`~hexopt.results.io`)."""
