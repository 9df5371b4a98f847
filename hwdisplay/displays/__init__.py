"""Display models, one module per technology, each a :class:`~hwdisplay.displays.base.DisplayModel`."""
