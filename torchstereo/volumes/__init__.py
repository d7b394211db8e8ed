"""torchstereo.volumes"""
