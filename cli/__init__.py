"""The ``gpdata`` command line: thin click commands over the gp_data library."""
