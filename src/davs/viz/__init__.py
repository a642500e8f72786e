"""Pictures (matplotlib, Agg; PNG out). Library code: draws and saves, never prints."""

from davs.viz.davs_plot import davs_legend_handles, plot_davs, save_davs_png

__all__ = ["davs_legend_handles", "plot_davs", "save_davs_png"]
