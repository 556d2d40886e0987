"""envs/suite"""
