"""Figures of runs: top views, Fig. 8-style snapshots, time series and GIFs
(:mod:`.plots`), made from run logs alone (:mod:`.report`)."""
