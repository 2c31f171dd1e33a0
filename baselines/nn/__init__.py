"""Building blocks shared by the learned methods: backbones, attention modules, view synthesis, losses."""
