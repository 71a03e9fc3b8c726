"""phenorig.daemon"""
