"""uavsearch: reproduce and extend MA-SD3 cooperative UAV-GV target search under jamming."""

__version__ = "0.1.0"
