from services.glove.service import main

main()
