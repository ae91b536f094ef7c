"""Trial analysis: ``compute`` turns bags into numbers and curves; ``report`` only draws and writes them."""
