"""DarkSLAM: self-supervised PoseNet (ECA) and DepthNet (DINO ResNet-50 + Selective Kernel), LoopNet."""
