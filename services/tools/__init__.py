"""Offline tools: evaluations and data generators that drive the simulator and a service's pure core in one process.

They sit above the services (they may import the simulator and any functional core) and below the CLI; no
service imports them. ``localization_eval`` replays simulated drives through the estimator, ``closed_loop``
runs the motion core against the simulated plant, ``vision_dataset`` renders labelled camera frames.
"""
