"""Tests here run single-threaded: on a machine shared by several test runs, two torch threads per process
spin against each other and small tensor ops get an order of magnitude slower."""
import torch

torch.set_num_threads(1)
