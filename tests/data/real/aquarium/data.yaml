train: train/images
val: valid/images
test: test/images

nc: 5
names: ['fish', 'jellyfish', 'shark', 'starfish', 'stingray']
