"""PACA's applications: the `paca` command, the simulated robot and the demos.

They sit outside the `paca` library because they drive the services and zenoh; `import paca` in a
notebook needs neither.
"""
