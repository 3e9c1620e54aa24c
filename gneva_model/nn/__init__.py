"""The network: layers, encoders and goal heads (GNeVA, the comparator), Normal-Wishart maths."""
