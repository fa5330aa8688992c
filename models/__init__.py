"""models: the OMPL expert, the student policy, its data, training and evaluation.

Built on ``terrains``; knows nothing of zenoh, HTTP or the browser.
"""
