"""The Hydra configs, installed as the package ``torchstereo.conf`` (see pyproject.toml).

Hydra reads them from the search path ``pkg://torchstereo.conf``; this file makes the folder an
importable package so that ``importlib.resources`` can open it from a wheel or a checkout.
"""
