"""torchstereo.io"""
