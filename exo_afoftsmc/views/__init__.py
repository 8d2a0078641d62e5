"""Ready-made views of a run: the Foxglove and PlotJuggler layouts of the paper's figures
(``layouts``) and the live Foxglove WebSocket bridge ``exo_foxglove`` (``foxglove_bridge``)."""
