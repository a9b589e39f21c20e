"""Shared test helpers, one topic a module; tests/conftest.py loads each as a pytest plugin (fixtures and
assertion rewriting), and tests import the plain functions from them: `from helpers.records import make_records`."""
