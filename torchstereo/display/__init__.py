"""torchstereo.display"""
