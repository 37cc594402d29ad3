"""What a finished run is shown as: table renderers, exports, plots, views, orthophotos, ``show`` and the
HTML page. Imports ``spec``, ``run`` and ``stats``."""
