"""Looking at results: the browser viewer (``aarmvs view``) and the HTML report of an output folder."""
