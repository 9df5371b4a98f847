"""hwdisplay: adaptive image synthesis for compressive displays, and the drivers that show the result.

The data flow (see ``docs/architecture.md``): scene → renderer → sampler → display model → synthesis
loop → display parameters → output.
"""

__version__ = "0.1.0"
