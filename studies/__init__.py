"""The shipped study files, installed as the package ``mowr_jax.shipped_studies``.

Each ``<name>.py`` defines ``STUDY = Study(...)``; find and load them with
``mowr_jax.studies.available_studies`` / ``load_study`` (``mowr-jax list``), never by importing
this package's modules. ``analysis.ipynb`` ships beside them (``mowr-jax notebook``).
"""
