"""Policies driving the sim: the built-in ones (random, scripted) and trained checkpoints, an episode
driven and measured (the paper's path metrics), and episodes recorded into datasets.

Above agents (a checkpoint policy is an agent's network) and below train and eval, which drive
policies through it.
"""
