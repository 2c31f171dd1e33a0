"""The SLAM back end of DarkSLAM, reusable by other methods: loop search, pose graph, dense map."""
