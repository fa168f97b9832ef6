"""The synthetic world: roads, traffic and the expert (`config`, `roads`, `traffic`, `scenario`), the
sensor that renders every vertex with a known Laplace scale (`sensor`), one scene as arrays
(`observe`), datasets and their cache (`dataset`), drawings of scenes (`plotting`) and the probe
that checks b can be read off the raster (`probe`)."""
