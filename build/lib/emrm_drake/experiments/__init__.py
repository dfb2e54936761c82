"""Experiments: the typed scenario, the station every experiment simulates, the controllers'
gain design, and the case study, single-link benchmark and joint sweep built on them."""
