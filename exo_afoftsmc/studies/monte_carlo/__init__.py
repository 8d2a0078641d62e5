"""Monte-Carlo robustness study of AFOFTSMC, CSMC and FTSMC on the offline loop (no ROS):
``exo_experiment --monte-carlo N --seed S``, docs/robustness.md.

- :mod:`.study`: what a draw samples and how (the seed, the distributions, ``-p`` values);
- :mod:`.variants`: the controllers, ``LAW[+OPTION...]``;
- :mod:`.draw_runs`: one run (a controller on a draw), its status and metrics;
- :mod:`.execution`: how the runs are executed (workers, order, progress);
- :mod:`.sweep`: the one-at-a-time sensitivity sweep of AFOFTSMC;
- :mod:`.stats`: the statistics over the runs; :mod:`.tables`: them as Markdown and CSV;
- :mod:`.figures` and :mod:`.report`: the figures and everything written under the output;
- :mod:`.cli`: the command line.
"""
