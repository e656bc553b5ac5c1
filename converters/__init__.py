"""Dataset converters, installed as ``occdata.converters``: one subpackage per source dataset."""
