"""gneva_model: the GNeVA network, its training, inference, metrics, baselines and exports."""
