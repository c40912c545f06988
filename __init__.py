"""lcdp: long-context diffusion policies in Drake."""

__version__ = "0.1.0"
