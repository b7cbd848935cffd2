"""lasernav SLAM: pure core (options, occupancy_grid, likelihood, correlative_matcher,
bruteforce_matcher, refine, slam) plus service.py (bus wiring) and bench.py."""
