"""Vector maps: Argoverse 1 XML, Argoverse 2 JSON and Lanelet2 readers → ``VectorMap``."""
